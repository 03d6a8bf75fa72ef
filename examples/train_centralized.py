"""Train one centralized PPO controller for the whole team, as a user's own script would.

The centralized env (``tocc_env/Coverage-v0``) observes the (N, D) block of every robot's local
view and takes an (N, 2) action; a flatten wrapper turns the observation into one vector for an
MLP. ``frame_skip=10`` makes one env step 0.1 s. A few thousand steps show the loop; a useful
controller needs ~10⁶ (or use ``tocc train``, which shares one policy across robots).

    python examples/train_centralized.py [--steps 4000]
"""

from __future__ import annotations

import argparse

import gymnasium
from gymnasium.wrappers import FlattenObservation
from stable_baselines3 import PPO

import tocc_env  # noqa: F401  (registers tocc_env/Coverage-v0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = FlattenObservation(gymnasium.make("tocc_env/Coverage-v0", scenario="paper",
                                            frame_skip=10))
    model = PPO("MlpPolicy", env, n_steps=512, batch_size=128, gamma=0.95, seed=args.seed,
                device="cpu", verbose=1)
    model.learn(args.steps)

    obs, _ = env.reset(seed=1000)
    total, steps, done = 0.0, 0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        total += info["time_cost"]
        steps += 1
        done = terminated or truncated
    print(f"episode-mean H_t from seed 1000: {total / steps:.0f}")


if __name__ == "__main__":
    main()

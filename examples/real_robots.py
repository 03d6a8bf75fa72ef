"""Real robots on the paper's scenario: unicycles of radius 1 m behind the barrier filter, with
limited sensing and communication, and the fastest robot failing at 30 s; greedy drives them.

    python examples/real_robots.py [--out docs/figures/real_robots.png] [--horizon 60]

Prints what the infos and the team report (collisions, least clearance, filter steps, the robots
left) and writes a frame of the last state, and one just after the failure.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

import tocc_env
from baselines import GreedyCentroidController
from tocc_env import scenarios


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/figures/real_robots.png")
    ap.add_argument("--horizon", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()
    sc = scenarios.paper(dynamics="unicycle", robot_radius=1.0, safety="barrier",
                         sensing_radius=15.0, comm_radius=30.0, failures=[(30.0, 2)],
                         horizon=args.horizon)
    env = tocc_env.parallel_env(sc, render_mode="rgb_array")
    policy = GreedyCentroidController(sc)
    obs, _ = env.reset(seed=args.seed)
    collided, least, frames = 0, np.inf, []
    while env.agents:
        # A robot that failed in the last step still has its final observation in obs, but
        # acts no more: act for env.agents only (PettingZoo's convention).
        obs, _, terms, _, infos = env.step(policy({a: obs[a] for a in env.agents}))
        info = next(iter(infos.values()))
        collided += info["collisions"] > 0
        least = min(least, info["min_separation"])
        if any(terms.values()) or not env.agents:
            frames.append(env.render())
    team = env.sim.team
    print(f"H_t at the end {env.sim.time_cost:.0f}; steps with a collision {collided}; least "
          f"clearance {least:.2f} m; filter changed {team.filtered_steps} steps, unsolved "
          f"{team.unsolved_steps}; robots alive {int(env.sim.alive.sum())} of {sc.n_robots}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(frames, axis=1)).save(out)
    print(f"wrote {out} (left: just after the failure, right: the end)")


if __name__ == "__main__":
    main()

"""``tocc train``: train a shared-policy agent (PPO by default, SAC as an option) on RobotVecEnv.

Writes into ``--out``: ``tb/`` (TensorBoard), ``checkpoint.zip`` + ``checkpoint.json`` (the latest,
replaced atomically every ``--checkpoint-every`` steps; ``--resume`` continues from it with the
same step counter), ``best.zip`` + ``best.json`` (the best periodic evaluation), ``model.zip`` +
``model.json`` (the end of training) and ``eval.jsonl`` (one line per evaluation). Each ``.json`` is
a model card that :func:`agents.load_policy` reads: the observation normalization as plain JSON,
the action repeat, the training arguments.

Periodic evaluation runs the current policy on the paper's scenario (its own dt, the agent
acting every ``--action-repeat`` steps) from ``--eval-starts`` starts with seeds 2000, 2001, …,
disjoint from the held-out starts 1000–1019 that model cards report, and compares the
episode-mean H_t with the reference controllers (``--eval-against``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from agents.policies import CARD_FORMAT, SB3Policy, normalization_card, read_card
from agents.sb3_adapter import RobotVecEnv
from tocc_env._io import atomic_write
from tocc_env.observation import ObservationLayout
from tocc_env.parallel_env import TOCCParallelEnv
from tocc_env.policy import Policy
from tocc_env.rollout import run_episode
from tocc_env.scenario import Scenario, agent_names
from tocc_env.scenarios import paper

EVAL_SEED0 = 2000
# Arguments that define the training world; --resume takes them from the checkpoint's card.
RESUME_KEYS = ("algo", "scenario", "n_robots", "reward", "envs", "action_repeat", "gamma")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    p.add_argument("--scenario", choices=["paper", "randomized"], default="randomized",
                   help="'randomized': a family of --n-robots robots resampled at every reset")
    p.add_argument("--n-robots", type=int, default=4,
                   help="team size of the randomized family (the paper's scenario has 4)")
    p.add_argument("--steps", type=int, default=2_000_000, help="total agent-steps (all robots)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.zip up to --steps in all; the "
                   "world and hyperparameters come from the checkpoint")
    p.add_argument("--reward", choices=["team", "marginal"], default="team")
    p.add_argument("--envs", type=int, default=8, help="world copies (x n-robots sub-envs)")
    p.add_argument("--action-repeat", type=int, default=10,
                   help="control steps per agent action (frame_skip): 10 = act every 0.1 s")
    p.add_argument("--gamma", type=float, default=0.95)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--n-steps", type=int, default=256, help="PPO rollout length per sub-env")
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--epochs", type=int, default=10, help="PPO epochs per rollout")
    p.add_argument("--net", type=int, nargs="+", default=[64, 64], help="MLP hidden sizes")
    p.add_argument("--log-std-init", type=float, default=-0.7)
    p.add_argument("--pretrain-greedy", type=int, default=0, metavar="STEPS",
                   help="behaviour-clone the greedy baseline for STEPS agent-steps first")
    p.add_argument("--checkpoint-every", type=int, default=100_000, metavar="STEPS")
    p.add_argument("--eval-every", type=int, default=200_000, metavar="STEPS", help="0: never")
    p.add_argument("--eval-starts", type=int, default=3)
    p.add_argument("--eval-against", nargs="*", default=["greedy", "lloyd"],
                   help="baselines.make_policy names to compare with")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import torch
    from stable_baselines3.common.callbacks import CallbackList

    if args.pretrain_greedy and args.algo != "ppo":
        raise SystemExit("--pretrain-greedy needs --algo ppo (it fits the policy mean and value head)")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.zip"
    earlier = 0.0   # wall seconds of the sessions before a resume
    before: dict[str, Any] = {}
    if args.resume:
        if not checkpoint.is_file():
            raise SystemExit(f"--resume: no checkpoint at {checkpoint}")
        before = read_card(checkpoint)
        earlier = float(before.get("wall_seconds", 0.0))
        # The world the model was trained in wins over this command's (default) arguments.
        for key in RESUME_KEYS:
            setattr(args, key, before.get("train", {}).get(key, getattr(args, key)))
    train_args = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    venv = RobotVecEnv(args.scenario, args.envs, n_robots=args.n_robots, reward=args.reward,
                       frame_skip=args.action_repeat)
    venv = VecNormalize(venv, gamma=args.gamma)
    if args.resume:
        model = _resume(args.algo, checkpoint, venv)
        # The model keeps its original hyperparameters: record those, not this command's defaults.
        train_args = {**before.get("train", {}), "steps": args.steps,
                      "resumed_at": [*before.get("train", {}).get("resumed_at", []),
                                     int(model.num_timesteps)]}
        print(f"resuming from {checkpoint} at step {model.num_timesteps}")
    else:
        model = _new_model(args, venv, out)
        if args.pretrain_greedy:
            pretrain_greedy(model, venv, args.pretrain_greedy, seed=args.seed)
    card = {"algo": args.algo, "action_repeat": args.action_repeat, "n_neighbors": 4,
            "risk_patch": 0, "train": train_args}
    def wall() -> float:
        return earlier + time.perf_counter() - t0

    callbacks: list[Any] = [CheckpointCallback(out, args.checkpoint_every, card, wall)]
    if args.eval_every:
        callbacks.append(EvalCallback(out, args.eval_every, args.eval_starts, args.eval_against,
                                      args.action_repeat, card))
    if not args.no_progress:
        callbacks.append(ProgressCallback(args.steps))
    remaining = args.steps - model.num_timesteps
    if remaining > 0:
        model.learn(remaining, callback=CallbackList(callbacks), tb_log_name="run",
                    reset_num_timesteps=not args.resume)
    final = {**card, "wall_seconds": wall()}
    save_model(model, out / "model.zip", final)
    save_model(model, checkpoint, final)
    print(f"trained to step {model.num_timesteps} in {final['wall_seconds']:.0f} s (all sessions); "
          f"model in {out / 'model.zip'}")
    return 0


def _new_model(args: argparse.Namespace, venv: VecNormalize, out: Path) -> BaseAlgorithm:
    from stable_baselines3 import PPO, SAC

    policy_kwargs = {"net_arch": list(args.net), "log_std_init": args.log_std_init}
    common = {"gamma": args.gamma, "learning_rate": args.lr, "seed": args.seed, "device": "cpu",
              "tensorboard_log": str(out / "tb"), "policy_kwargs": policy_kwargs, "verbose": 0}
    if args.algo == "ppo":
        return PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=args.batch_size,
                   n_epochs=args.epochs, **common)
    # SAC learns from every sub-env's transition; a few gradient steps per env step keep pace.
    return SAC("MlpPolicy", venv, batch_size=256, buffer_size=500_000, train_freq=1,
               gradient_steps=2, learning_starts=10_000, **common)


def _resume(algo: str, checkpoint: Path, venv: VecNormalize) -> BaseAlgorithm:
    from stable_baselines3 import PPO, SAC

    card = read_card(checkpoint)
    _load_normalization(venv, card)
    return {"ppo": PPO, "sac": SAC}[algo].load(checkpoint, env=venv, device="cpu")


def _load_normalization(venv: VecNormalize, card: dict[str, Any]) -> None:
    norm = card.get("normalization")
    if norm is not None:
        venv.obs_rms.mean = np.asarray(norm["mean"])
        venv.obs_rms.var = np.asarray(norm["var"])
        venv.obs_rms.count = float(norm["count"])
    ret = card.get("return_normalization")
    if ret is not None:
        venv.ret_rms.mean, venv.ret_rms.var = float(ret["mean"]), float(ret["var"])
        venv.ret_rms.count = float(ret["count"])


def save_model(model: BaseAlgorithm, path: Path, card: dict[str, Any]) -> None:
    """Write ``path`` (.zip), then its card (.json), each atomically (temp file, then one rename),
    so a crash mid-write never leaves a torn file."""
    venv = model.get_env()
    full = {"format": CARD_FORMAT, **card, "num_timesteps": int(model.num_timesteps),
            "normalization": normalization_card(venv)}
    if getattr(venv, "norm_reward", False):
        r = venv.ret_rms
        full["return_normalization"] = {"mean": float(r.mean), "var": float(r.var),
                                        "count": float(r.count)}
    with atomic_write(path, "wb") as fh:
        model.save(fh)
    with atomic_write(path.with_suffix(".json")) as fh:
        fh.write(json.dumps(full, indent=1))


def live_policy(model: BaseAlgorithm, action_repeat: int, scenario: Scenario) -> SB3Policy:
    """The model being trained as a protocol policy (current observation statistics)."""
    return SB3Policy(model.policy, scenario, action_repeat=action_repeat,
                     normalization=normalization_card(model.get_env()),
                     layout=ObservationLayout(), name="training")


def evaluate(policy: Policy, seeds: list[int]) -> float:
    """Mean over ``seeds`` of the episode-mean H_t on the paper's scenario."""
    env = TOCCParallelEnv("paper")
    return float(np.mean([run_episode(env, policy, seed=s).mean_time_cost for s in seeds]))


def pretrain_greedy(model: BaseAlgorithm, venv: VecNormalize, steps: int, *, seed: int, epochs: int = 10) -> None:
    """Behaviour cloning from the greedy baseline, so PPO starts from a competent controller.

    Greedy drives ``steps`` agent-steps (with a little action noise, to see its own mistakes
    corrected); the policy mean is fitted to its actions and the value head to the discounted
    returns of those episodes, so the first PPO updates do not wreck the cloned policy with the
    gradients of an untrained critic. Observations and rewards are normalized with the
    statistics at the end of collection, the ones PPO then starts from.
    """
    import torch

    from baselines import make_policy

    base, gamma = venv.venv, model.gamma
    n = base.n_robots
    rng = np.random.default_rng(seed)
    venv.seed(seed)
    venv.reset()
    experts = [make_policy("greedy", sc) for sc in base.scenarios]
    raw_obs, actions, rewards, dones = [], [], [], []
    for _ in range(max(1, steps // base.num_envs)):
        obs = venv.get_original_obs()
        act = np.concatenate([_expert_actions(experts[b], obs[b * n:(b + 1) * n])
                              for b in range(base.n_copies)])
        _, _, done, _ = venv.step(np.clip(act + rng.normal(0.0, 0.05, act.shape), -1, 1))
        raw_obs.append(obs)
        actions.append(act)
        rewards.append(venv.get_original_reward())
        dones.append(done)
        for b in np.flatnonzero(done[::n]):
            experts[b] = make_policy("greedy", base.scenarios[b])
    returns = np.zeros((len(rewards), base.num_envs))
    scale = np.sqrt(venv.ret_rms.var + venv.epsilon)
    future = np.zeros(base.num_envs)
    for k in range(len(rewards) - 1, -1, -1):
        future = np.clip(rewards[k] / scale, -venv.clip_reward, venv.clip_reward) \
            + gamma * future * (1.0 - dones[k])
        returns[k] = future
    x = torch.as_tensor(venv.normalize_obs(np.concatenate(raw_obs)), dtype=torch.float32)
    y = torch.as_tensor(np.clip(np.concatenate(actions), -1, 1), dtype=torch.float32)
    g = torch.as_tensor(returns.reshape(-1), dtype=torch.float32)
    opt = torch.optim.Adam(model.policy.parameters(), lr=1e-3)
    for _ in range(epochs):
        for idx in torch.randperm(len(x)).split(256):
            dist = model.policy.get_distribution(x[idx])
            act_loss = ((dist.distribution.mean - y[idx]) ** 2).mean()
            value_loss = ((model.policy.predict_values(x[idx]).squeeze(-1) - g[idx]) ** 2).mean()
            opt.zero_grad()
            (act_loss + 0.5 * value_loss).backward()
            opt.step()
    print(f"pretrained on {len(x)} greedy steps: action MSE {act_loss.item():.4f}, "
          f"value MSE {value_loss.item():.4f}")


def _expert_actions(expert: Policy, obs: np.ndarray) -> np.ndarray:
    agents = agent_names(len(obs))
    act = expert({a: obs[i] for i, a in enumerate(agents)})
    return np.stack([np.asarray(act[a], dtype=float) for a in agents])


class CheckpointCallback(BaseCallback):
    """Every ``every`` agent-steps, replace ``out/checkpoint.zip`` + ``.json`` atomically; the card
    records the wall time so far (``wall()``), which a resumed run adds to."""

    def __init__(self, out: Path, every: int, card: dict[str, Any], wall: Callable[[], float]):
        super().__init__()
        self.path, self.every, self.card, self.wall = out / "checkpoint.zip", every, card, wall
        self._next = 0

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            save_model(self.model, self.path, {**self.card, "wall_seconds": self.wall()})
            self._next += self.every
        return True


class EvalCallback(BaseCallback):
    """Every ``every`` agent-steps, score the policy on the paper's scenario against baselines,
    log to TensorBoard (``eval/*``) and ``eval.jsonl``, and keep the best model as ``best.zip``."""

    def __init__(self, out: Path, every: int, starts: int, against: list[str], action_repeat: int,
                 card: dict[str, Any]):
        super().__init__()
        self.out, self.every, self.card = out, every, card
        self.seeds = list(range(EVAL_SEED0, EVAL_SEED0 + starts))
        self.against, self.repeat = against, action_repeat
        self.reference: dict[str, float] = {}
        self.best = np.inf
        self._next = 0

    def _on_training_start(self) -> None:
        # A fresh run is scored at its first step too: the baseline a (pretrained) start sets.
        self._next = self.num_timesteps if self.num_timesteps == 0 else \
            (self.num_timesteps // self.every + 1) * self.every
        best = self.out / "best.json"
        if best.is_file():
            self.best = json.loads(best.read_text()).get("eval_time_cost", np.inf)
        if self.against:
            from baselines import make_policy
            sc = paper()
            self.reference = {name: evaluate(make_policy(name, sc), self.seeds)
                              for name in self.against}

    def _on_step(self) -> bool:
        if self.num_timesteps < self._next:
            return True
        self._next += self.every
        score = evaluate(live_policy(self.model, self.repeat, paper()), self.seeds)
        row = {"step": int(self.num_timesteps), "time_cost": score}
        self.logger.record("eval/time_cost", score)
        for name, ref in self.reference.items():
            row[f"ratio_{name}"] = score / ref
            self.logger.record(f"eval/ratio_{name}", score / ref)
        with open(self.out / "eval.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        if score < self.best:
            self.best = score
            save_model(self.model, self.out / "best.zip", {**self.card, "eval_time_cost": score})
        return True


class ProgressCallback(BaseCallback):
    """A tqdm bar over agent-steps (SB3's own bar needs ``rich``, which is not a dependency)."""

    def __init__(self, total: int):
        super().__init__()
        self.total = total
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm
        self.bar = tqdm(total=self.total, initial=self.num_timesteps, unit="step",
                        unit_scale=True, dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()

"""Distributed PPO with RLlib (Ray): one policy shared by every robot, for users who outgrow one machine.

Every robot of ``tocc_env.parallel_env`` maps to the same RLlib module ("shared"), wrapped in
RLlib's ``ParallelPettingZooEnv``; env runners sample in parallel on whatever the Ray cluster has.
The same command runs on a laptop (a local Ray instance) and on a multi-node cluster::

    python -m agents.rllib_train --iterations 50 --num-env-runners 2          # local
    ray start --head --port=6379                                               # head node
    ray start --address=HEAD_IP:6379                                           # every other node
    python -m agents.rllib_train --address auto --num-env-runners 32           # on the head node

Ray is optional (the ``distributed`` extra): this module imports without it and every entry point
raises an ImportError that says what to install.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from tocc_env.scenarios import RandomizedFamily

ENV_NAME = "tocc_env_parallel_v0"
MODULE_ID = "shared"
_MISSING_RAY = ("RLlib training needs Ray: install the 'distributed' extra "
                "(pip install 'tocc-env[distributed]', or pip install -e '.[distributed]')")


def require_ray() -> Any:
    """The ``ray`` module, or an ImportError that names the extra to install."""
    try:
        import ray
        import ray.rllib
    except ImportError as exc:
        raise ImportError(f"{_MISSING_RAY}; import failed: {exc}") from exc
    return ray


def make_env(config: dict[str, Any]) -> Any:
    """RLlib env creator: ``ParallelPettingZooEnv(tocc_env.parallel_env(**config))``.

    ``config["scenario"] == "randomized"`` means a world resampled at every reset (a
    :class:`~tocc_env.scenarios.RandomizedFamily` of ``config["n_robots"]`` robots, as the SB3
    training uses), not one fixed draw; the other keys go to ``parallel_env`` (scenario fields such
    as ``frame_skip``, and ``reward``, ``n_neighbors`` …).
    """
    require_ray()
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import tocc_env

    options = dict(config)
    scenario = options.pop("scenario", "randomized")
    if scenario == "randomized":
        n_robots = options.pop("n_robots", 4)
        env_keys = {"reward", "reward_scale", "n_neighbors", "risk_patch", "render_mode"}
        changes = {k: options.pop(k) for k in list(options) if k not in env_keys}
        scenario = RandomizedFamily(n_robots, changes)
    return ParallelPettingZooEnv(tocc_env.parallel_env(scenario, **options))


def build_config(env_config: dict[str, Any], *, num_env_runners: int = 2,
                 envs_per_runner: int = 1, num_learners: int = 0, train_batch: int = 4000,
                 minibatch: int = 256, epochs: int = 10, lr: float = 3e-4, gamma: float = 0.95,
                 hidden: tuple[int, ...] = (64, 64), seed: int | None = 0) -> Any:
    """The PPO config: one module shared by all robots (γ = 0.95 did better than 0.99 in
    DESIGN.md's prototype). ``train_batch`` counts env steps per learner."""
    require_ray()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_env)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config)
        .multi_agent(policies={MODULE_ID},
                     policy_mapping_fn=lambda agent_id, episode, **kwargs: MODULE_ID)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={
            MODULE_ID: RLModuleSpec(model_config=DefaultModelConfig(
                fcnet_hiddens=list(hidden), vf_share_layers=False))}))
        .env_runners(num_env_runners=num_env_runners, num_envs_per_env_runner=envs_per_runner)
        .learners(num_learners=num_learners)
        .training(train_batch_size_per_learner=train_batch, minibatch_size=minibatch,
                  num_epochs=epochs, lr=lr, gamma=gamma)
        .debugging(seed=seed)
    )


def _metric(result: dict[str, Any], key: str) -> float:
    value = result.get("env_runners", {}).get(key, math.nan)
    return float(value) if value is not None else math.nan


def train(iterations: int, env_config: dict[str, Any], *, address: str | None = None,
          num_cpus: int | None = None, out: str | Path | None = None, restore: str | Path | None = None,
          checkpoint_every: int = 10, verbose: bool = True, **config_options: Any) -> list[dict]:
    """Run ``iterations`` PPO iterations and return one summary per iteration.

    ``address`` joins a running cluster (``"auto"`` or ``"HEAD_IP:6379"``); without it a local
    Ray instance of ``num_cpus`` CPUs is started (and shut down at the end). ``out`` gets a
    checkpoint every ``checkpoint_every`` iterations and at the end; ``restore`` resumes from one.
    ``config_options`` go to :func:`build_config`.
    """
    if iterations < 1:
        raise ValueError(f"iterations must be ≥ 1, got {iterations}")
    ray = require_ray()
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else num_cpus,
                 include_dashboard=False, log_to_driver=verbose)
    algo = build_config(env_config, **config_options).build_algo()
    try:
        if restore is not None:
            algo.restore_from_path(str(Path(restore).resolve()))
        history = []
        for i in range(1, iterations + 1):
            t0 = time.perf_counter()
            result = algo.train()
            summary = {"iteration": i,
                       "episode_return_mean": _metric(result, "episode_return_mean"),
                       "env_steps": int(result.get("num_env_steps_sampled_lifetime", 0)),
                       "seconds": time.perf_counter() - t0}
            history.append(summary)
            if verbose:
                print(f"iter {i:4d}  return {summary['episode_return_mean']:10.3f}  "
                      f"env steps {summary['env_steps']:9d}  {summary['seconds']:6.1f} s", flush=True)
            if out is not None and (i % checkpoint_every == 0 or i == iterations):
                algo.save_to_path(str(Path(out).resolve()))
        return history
    finally:
        algo.stop()
        if started:
            ray.shutdown()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--iterations", type=int, default=50, help="PPO iterations (default 50)")
    parser.add_argument("--scenario", default="randomized",
                        help="'randomized' (a new world every reset, default) or 'paper'")
    parser.add_argument("--n-robots", type=int, default=4, help="team size of randomized worlds")
    parser.add_argument("--frame-skip", type=int, default=10,
                        help="control steps per env step (action repeat, default 10)")
    parser.add_argument("--horizon", type=float, help="episode length override, s")
    parser.add_argument("--reward", default="team", choices=["team", "marginal", "cell"])
    parser.add_argument("--address", help="Ray cluster to join ('auto' or HEAD_IP:6379); "
                        "default: start a local Ray instance")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray instance")
    parser.add_argument("--num-env-runners", type=int, default=2,
                        help="parallel sampling actors (default 2)")
    parser.add_argument("--envs-per-runner", type=int, default=1)
    parser.add_argument("--num-learners", type=int, default=0,
                        help="remote learner actors (0: learn in the driver)")
    parser.add_argument("--train-batch", type=int, default=4000,
                        help="env steps per iteration and learner (default 4000)")
    parser.add_argument("--minibatch", type=int, default=256)
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--gamma", type=float, default=0.95)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/rllib", help="checkpoint folder (default runs/rllib)")
    parser.add_argument("--restore", help="checkpoint folder to resume from")
    parser.add_argument("--checkpoint-every", type=int, default=10)


def run(args: argparse.Namespace) -> int:
    env_config: dict[str, Any] = {"scenario": args.scenario, "n_robots": args.n_robots,
                                  "frame_skip": args.frame_skip, "reward": args.reward}
    if args.scenario != "randomized":
        env_config.pop("n_robots")
    if args.horizon:
        env_config["horizon"] = args.horizon
    try:
        train(args.iterations, env_config, address=args.address, num_cpus=args.num_cpus,
              out=args.out, restore=args.restore, checkpoint_every=args.checkpoint_every,
              num_env_runners=args.num_env_runners, envs_per_runner=args.envs_per_runner,
              num_learners=args.num_learners, train_batch=args.train_batch,
              minibatch=args.minibatch, epochs=args.epochs, lr=args.lr, gamma=args.gamma,
              seed=args.seed)
    except ImportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"checkpoint: {Path(args.out).resolve()}")
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="python -m agents.rllib_train",
                                      description=__doc__.splitlines()[0])
    add_arguments(_parser)
    sys.exit(run(_parser.parse_args()))

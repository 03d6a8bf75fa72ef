"""TorchRL speed on the paper preset: the natively batched ``CoverageTorchEnv`` against TorchRL's
own batching, a ``SerialEnv`` over B ``PettingZooWrapper``s of the ParallelEnv.

Both take the step a TorchRL collector takes, ``env.step_and_maybe_reset(td)`` (a fixed action,
so the time is the env's alone), B = 64 worlds each; their runs are taken in turn in one process
and the ratio is of times measured in the same run (these machines are shared). World-steps/s
counts one world advancing one env step.

    python benchmarks/bench_torchrl.py [--num-envs 64] [--seconds 1] [--repeats 5]
                                       [--out docs/figures/torchrl_speed.md]
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Callable
from pathlib import Path

import torch
import torchrl
from _harness import timed_interleaved
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, SerialEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType

import tocc_env
from tocc_env._io import atomic_write
from tocc_env.torchrl import CoverageTorchEnv

NATIVE = "CoverageTorchEnv (native batch)"
SERIAL = "SerialEnv × PettingZooWrapper (reference)"


def wrapper_env(seed: int) -> PettingZooWrapper:
    """The ParallelEnv as TorchRL wraps it, in BenchMARL's one group ``"agents"``."""
    return PettingZooWrapper(tocc_env.parallel_env("paper"), use_mask=False,
                             categorical_actions=False, return_state=True, seed=seed,
                             group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)


def collector_step(env: EnvBase) -> Callable[[], None]:
    """One ``step_and_maybe_reset`` of every world per call, under a fixed action."""
    td: TensorDictBase = env.reset()
    action = torch.tensor([0.3, -0.2]).expand(td["agents", "observation"].shape[:-1] + (2,))

    def step() -> None:
        nonlocal td
        td["agents", "action"] = action.clone()
        _, td = env.step_and_maybe_reset(td)
    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=64, help="worlds per env (B)")
    ap.add_argument("--seconds", type=float, default=1.0, help="duration of each timing sample")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, help="also write the Markdown table to this file")
    args = ap.parse_args()

    b = args.num_envs
    native = CoverageTorchEnv("paper", num_envs=b, seed=0)
    serial = SerialEnv(b, [lambda s=s: wrapper_env(s) for s in range(b)])
    times = timed_interleaved({NATIVE: collector_step(native), SERIAL: collector_step(serial)},
                              args.seconds, args.repeats)
    ref, ref_best = times[SERIAL]
    lines = [(f"Paper preset (N = 4, 100² grid), B = {b} worlds, `step_and_maybe_reset` under a "
              f"fixed action. Medians of {args.repeats} runs of ~{args.seconds} s, the rows' runs "
              f"taken in turn; '(best)' the fastest run. torch {torch.__version__}, torchrl "
              f"{torchrl.__version__}, {torch.get_num_threads()} torch threads, "
              f"{platform.processor() or platform.machine()}, load average "
              f"{os.getloadavg()[0]:.1f} at the end."), "",
             "| env | time per batched step | (best) | world-steps/s | × SerialEnv | (best) |",
             "|---|---:|---:|---:|---:|---:|"]
    for name, (sec, best) in times.items():
        lines.append(f"| {name} | {sec * 1e3:.2f} ms | {best * 1e3:.2f} ms | {b / sec:,.0f} | "
                     f"{ref / sec:.1f} | {ref_best / best:.1f} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        with atomic_write(args.out) as fh:
            fh.write(table + "\n")
    native.close()
    serial.close()


if __name__ == "__main__":
    main()

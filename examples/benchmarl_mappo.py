"""Train MAPPO with BenchMARL on the paper's scenario, then benchmark the checkpoint.

    python examples/benchmarl_mappo.py                      # a short real run (minutes on 2 cores)
    python examples/benchmarl_mappo.py --iterations 2 --frames-per-batch 200 --out /tmp/bm
    python examples/benchmarl_mappo.py --task randomized --n-robots 6 --algorithm ippo --model gnn

It runs BenchMARL's own ``Experiment`` on the ``tocc/paper`` task (:mod:`agents.benchmarl.task`,
its fields from ``agents/benchmarl/conf/tocc/paper.yaml``), saves the experiment under ``--out``
and prints the ``tocc benchmark`` command that compares the checkpoint with greedy, fixed-time
and Lloyd on held-out starts. Needs the ``benchmarl`` extra (see the README).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from agents.benchmarl.task import TOCCTask
from agents.benchmarl.training import ALGORITHMS, MODELS, build_experiment, latest_checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=10,
                        help="training iterations (default 10: a short real run)")
    parser.add_argument("--frames-per-batch", type=int, default=3000,
                        help="env steps (of the team) collected per iteration (default 3000)")
    parser.add_argument("--envs", type=int, default=10, help="worlds sampled at once (default 10)")
    parser.add_argument("--task", choices=["paper", "randomized"], default="paper")
    parser.add_argument("--n-robots", type=int, default=4, help="team size of --task randomized")
    parser.add_argument("--algorithm", choices=sorted(ALGORITHMS), default="mappo")
    parser.add_argument("--model", choices=sorted(MODELS), default="mlp", help="actor model")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/benchmarl", help="experiment folder parent")
    args = parser.parse_args(argv)

    import torch

    # The env's kernels run on numba threads; at these network sizes torch's own threads only
    # compete with them on a small machine (2 cores: 139 frames/s with 1 thread, 95 with 2).
    torch.set_num_threads(1)
    task_enum = TOCCTask.PAPER if args.task == "paper" else TOCCTask.RANDOMIZED
    task = task_enum.get_from_yaml()
    if args.task == "randomized":
        task = task_enum.get_task({**task.config, "n_robots": args.n_robots})
    experiment = build_experiment(task, args.out, algorithm=args.algorithm, model=args.model,
                                  iterations=args.iterations,
                                  frames_per_batch=args.frames_per_batch, n_envs=args.envs,
                                  minibatch=min(600, args.frames_per_batch),
                                  seed=args.seed)
    start = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - start
    checkpoint = latest_checkpoint(experiment)
    folder = Path(experiment.folder_name)
    print(f"\n{args.algorithm} on tocc/{args.task}: {experiment.total_frames} frames in "
          f"{seconds:.0f} s ({experiment.total_frames / seconds:.0f} frames/s), mean return of "
          f"the last iteration {experiment.mean_return:.3f}")
    print(f"checkpoint: {checkpoint}")
    # Training's worlds start from the seeds seed .. seed + envs - 1: evaluate on others.
    print(f"benchmark it on 20 held-out starts (loading it runs code from it, hence "
          f"--trust-checkpoints):\n"
          f"  tocc benchmark --policies greedy fixed_time lloyd {folder} --trust-checkpoints "
          f"--scenarios paper --seeds $(seq 100 119) --accident-rate 0")
    if args.task == "randomized" and args.n_robots != 4:
        print(f"(the paper's scenario has 4 robots: a policy acts for the team size it was "
              f"trained with, {args.n_robots})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Env speed on the paper preset: kernel per call, ParallelEnv and Gymnasium steps/s, peak memory.

Each time is the median of repeated runs, the rows' runs taken in turn; the plain numpy partition
on the same grid is measured in the same run, and every result is also given as a ratio to it
(these machines are shared).

    python benchmarks/bench_env.py [--seconds 0.5] [--out results.md]
"""

from __future__ import annotations

import argparse
import resource
import tracemalloc

import numpy as np
from _harness import gym_env_step, parallel_env_step, timed_interleaved

from tocc_env import scenarios
from tocc_env.partition import partition, partition_numpy


def _peak_traced(fn) -> int:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5, help="duration of each timing sample")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", help="also write the Markdown table to this file")
    args = ap.parse_args()

    sc = scenarios.paper()
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, sc.side, (sc.n_robots, 2))
    dens = sc.risk.grid(3.0)
    speeds = sc.speeds_array
    partition(pos, speeds, dens, sc.side)      # compile outside the timing
    times = timed_interleaved({
        "numpy broadcasting partition (reference)":
            lambda: partition_numpy(pos, speeds, dens, sc.side),
        "partition kernel": lambda: partition(pos, speeds, dens, sc.side),
        "risk density on the grid": lambda: sc.risk.grid(3.0, out=dens),
        "ParallelEnv.step (dict API)": parallel_env_step(sc),
        "ParallelEnv.step, 8 × 8 risk map": parallel_env_step(sc, risk_map=8),
        "ParallelEnv.step, risk map and its rate": parallel_env_step(sc, risk_map=8,
                                                                     risk_rate=True),
        "Gymnasium env step (make, wrappers)": gym_env_step(sc),
    }, args.seconds, args.repeats)
    numpy_ref, numpy_best = times["numpy broadcasting partition (reference)"]
    step = parallel_env_step(sc)
    peak_step = _peak_traced(lambda: [step() for _ in range(100)])
    peak_numpy = _peak_traced(lambda: partition_numpy(pos, speeds, dens, sc.side))
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    memory = {"numpy broadcasting partition (reference)": f"{peak_numpy / 1e6:.2f} MB traced",
              "partition kernel": "O(N + G)",
              "ParallelEnv.step (dict API)": f"{peak_step / 1e6:.3f} MB traced over 100 steps"}
    lines = [(f"Paper preset: N = {sc.n_robots}, {sc.resolution}² grid; "
              f"peak RSS of this process {rss_mb:.0f} MB. Medians of {args.repeats} runs of "
              f"~{args.seconds} s, the rows' runs taken in turn; '(best)' the fastest run."), "",
             "| what | time per call | (best) | per second | × numpy partition | (best) | memory |",
             "|---|---:|---:|---:|---:|---:|---|"]
    for name, (sec, best) in times.items():
        lines.append(f"| {name} | {sec * 1e6:.1f} µs | {best * 1e6:.1f} µs | {1 / sec:,.0f} | "
                     f"{sec / numpy_ref:.3f} | {best / numpy_best:.3f} | {memory.get(name, '')} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(table + "\n")


if __name__ == "__main__":
    main()

"""What obstacles cost: the geodesic step and kernel against the convex ones, in one run.

    python benchmarks/bench_obstacles.py [--seconds 1.0] [--repeats 5] [--out docs/figures/obstacles_speed.md]

Two ratios, each side timed in turn (``timed_interleaved``) so that the machine's load falls on
both alike:

- the ParallelEnv step of the warehouse map (4 robots, 100², 10 racks: 40 obstacle vertices)
  against the paper's convex step (4 robots, 100²);
- the kernel with 64 robots on 400², the warehouse's racks against no obstacles
  (:func:`~tocc_env.geodesic.geodesic_partition` against :func:`~tocc_env.partition.partition`).

It also reports the static tables' memory and build time (the corner-to-cell distances).
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
from _harness import parallel_env_step, timed_interleaved

from tocc_env.geodesic import geodesic_partition
from tocc_env.geometry import FreeSpace
from tocc_env.partition import partition
from tocc_env.scenarios import get, paper


def _kernels(n: int, robots: int) -> tuple[dict, dict]:
    world = get("warehouse", resolution=n)
    t0 = time.perf_counter()
    free = FreeSpace(world.side, world.area, world.obstacles, n)
    table = free.table
    built = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    points = rng.uniform(0.0, world.side, (4 * robots, 2))
    pos = np.ascontiguousarray(points[free.contains(points)][:robots])
    speeds = rng.uniform(5.0, 14.0, len(pos))
    density = world.risk.grid(0.0)
    plain = paper(resolution=n).risk.grid(0.0)
    steps = {"convex kernel": lambda: partition(pos, speeds, plain, world.side),
             "geodesic kernel": lambda: geodesic_partition(pos, speeds, density, free)}
    return steps, {"vertices": len(free.vertices), "edges": len(free.edges),
                   "table MB": table.nbytes / 2**20, "table s": built, "robots": len(pos)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="docs/figures/obstacles_speed.md")
    args = ap.parse_args()
    env_steps = {"paper step": parallel_env_step(paper()),
                 "warehouse step": parallel_env_step(get("warehouse"))}
    env = timed_interleaved(env_steps, args.seconds, args.repeats)
    small = _kernels(100, 4)[1]
    steps, big = _kernels(400, 64)
    kern = timed_interleaved(steps, args.seconds, args.repeats)
    step_ratio = env["warehouse step"][1] / env["paper step"][1]
    kernel_ratio = kern["geodesic kernel"][1] / kern["convex kernel"][1]
    lines = [
        "# Obstacles: speed", "",
        (f"`python benchmarks/bench_obstacles.py` on {platform.machine()}, "
         f"{args.repeats} interleaved runs of ~{args.seconds} s per side; best (median) per "
         "call, ratios of the bests. Shared 2-core machine: read the ratios."), "",
        "| what | obstacles | without | ratio | target |", "|---|---:|---:|---:|---:|",
        (f"| ParallelEnv step, 4 robots, 100², warehouse ({small['vertices']} corners, "
         f"{small['edges']} edges) vs paper | {1e3 * env['warehouse step'][1]:.3f} "
         f"({1e3 * env['warehouse step'][0]:.3f}) ms | {1e3 * env['paper step'][1]:.3f} "
         f"({1e3 * env['paper step'][0]:.3f}) ms | {step_ratio:.1f}× | ≤ 3× |"),
        (f"| kernel, {big['robots']} robots, 400², warehouse vs none | "
         f"{1e3 * kern['geodesic kernel'][1]:.2f} ({1e3 * kern['geodesic kernel'][0]:.2f}) ms | "
         f"{1e3 * kern['convex kernel'][1]:.2f} ({1e3 * kern['convex kernel'][0]:.2f}) ms | "
         f"{kernel_ratio:.1f}× | ≤ 10× |"), "",
        (f"Static corner-to-cell tables: {small['table MB']:.1f} MB built in "
         f"{small['table s']:.2f} s at 100², {big['table MB']:.1f} MB in {big['table s']:.2f} s "
         "at 400² (once per world; the first build includes compiling)."), ""]
    text = "\n".join(lines)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    tmp.replace(out)


if __name__ == "__main__":
    main()

"""Scaling of the envs: single-env steps, the batched vector envs and SB3 adapter, and a soak run.

Measured in one run, on the paper preset (N = 4, 100² grid), each against the plain numpy
broadcasting partition (``partition_numpy``) timed in the same run, since these machines are
shared: the ratio column is the time per env step of one world over the time of that one numpy
partition (below 1: a whole env step costs less than the reference's partition alone).

- ``ParallelEnv.step`` and the Gymnasium env step (``gymnasium.make``, with its wrappers);
- ``CoverageVectorEnv`` (``gymnasium.make_vec``, the vector entry point) at the largest B;
- the SB3 adapter ``RobotVecEnv`` at B ∈ {1, 16, 64, 256} worlds, agent-steps/s (one agent-step
  = one robot's transition), at ``frame_skip`` 10 (as in training) and 1, and the per-world loop
  ``CoverageSimLoop`` under the same B as the un-batched reference;
- peak memory of each over building it and 50 steps: growth of the resident set (VmHWM, reset
  through /proc/self/clear_refs, above the RSS after imports and a warm-up), each in a fresh
  process (a warm heap would hide it; ``--quick`` measures in-process, a lower bound), and the
  tracemalloc peak (numpy allocations; numba's own are invisible to it);
- a soak: 10⁶ ``ParallelEnv`` steps of the paper preset with a 600-step horizon (so it resets
  every 600 steps) under random actions, RSS sampled every 50 000 steps, every observation and
  reward checked for NaN / inf.

Writes ``bench_scale.md`` (tables), ``bench_scale.json`` (all numbers) and ``bench_scale.png``
(agent-steps/s against B; the soak's RSS curve) to ``--out``. ``--quick`` runs a reduced version
(shorter timings, a 20 000-step soak) in well under a minute.

    python benchmarks/bench_scale.py [--quick] [--out docs/figures] [--threads T]
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium
import numba
import numpy as np
from _harness import gym_env_step, parallel_env_step, timed_steps

import tocc_env
from agents.sb3_adapter import RobotVecEnv
from tocc_env import scenarios
from tocc_env.partition import partition_numpy
from tocc_env.vector_env import CoverageSimLoop

WORLDS = (1, 16, 64, 256)
TARGET = 100_000   # agent-steps/s at B = 256 (an order of magnitude above VMAS's 1k–10k)


@dataclass
class Row:
    """One measured configuration."""

    name: str
    worlds: int
    frame_skip: int
    seconds_per_step: float    # one step of all worlds, median of the repeats
    agent_steps_per_s: float   # robots × worlds × steps per second, at the median
    best_agent_steps_per_s: float   # the same at the best repeat
    ratio_to_numpy: float      # seconds per step per world / numpy partition seconds
    rss_mb: float              # resident-set growth over the measurement
    traced_mb: float           # tracemalloc peak of a short run


# ---- measuring ----------------------------------------------------------------------------------
def _status_kb(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def _reset_peak() -> bool:
    """Reset the resident-set high-water mark (Linux ≥ 4.0); False where that is not allowed."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        return False
    return True


def _memory(make: Callable[[], Callable[[], None]], steps: int = 50) -> tuple[float, float]:
    """(RSS growth, tracemalloc peak), MB, of building ``make()``'s env and ``steps`` steps."""
    gc.collect()
    if not _reset_peak():
        raise RuntimeError("cannot reset the RSS high-water mark (/proc/self/clear_refs)")
    base = _status_kb("VmRSS")
    step = make()
    for _ in range(steps):
        step()
    rss = (_status_kb("VmHWM") - base) / 1024
    del step
    gc.collect()
    tracemalloc.start()
    step = make()
    for _ in range(20):
        step()
    traced = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return rss, traced


def _memory_in_child(kind: str, worlds: int, frame_skip: int) -> tuple[float, float]:
    """:func:`_memory` in a fresh interpreter, after a warm-up (imports, numba's code)."""
    out = subprocess.run([sys.executable, __file__, "--memory-of", kind, str(worlds),
                          str(frame_skip)], capture_output=True, text=True, check=True)
    rss, traced = json.loads(out.stdout.strip().splitlines()[-1])
    return rss, traced


def _measure(kind: str, worlds: int, sc, *, numpy_seconds: float, seconds: float, repeats: int,
             fresh: bool) -> Row:
    """Time ``kind``'s step at ``worlds`` worlds and take its memory."""
    gc.collect()
    per_step, best = timed_steps(MAKERS[kind](sc, worlds)(), seconds, repeats)
    gc.collect()
    rss, traced = (_memory_in_child(kind, worlds, sc.frame_skip) if fresh
                   else _memory(MAKERS[kind](sc, worlds)))
    agents = worlds * sc.n_robots
    return Row(kind, worlds, sc.frame_skip, per_step, agents / per_step, agents / best,
               per_step / worlds / numpy_seconds, rss, traced)


def _parallel_env(sc, count: int):
    return lambda: parallel_env_step(sc)


def _gym_env(sc, count: int):
    return lambda: gym_env_step(sc)


def _vector_env(sc, count: int):
    def make():
        envs = gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=count, scenario=sc,
                                  vectorization_mode="vector_entry_point")
        envs.reset(seed=0)
        actions = np.random.default_rng(0).uniform(-1, 1, envs.action_space.shape)

        def step():
            envs.step(actions)
        return step
    return make


def _sb3_adapter(sc, count: int):
    def make():
        venv = RobotVecEnv(sc, count)
        venv.seed(0)
        venv.reset()
        bank = np.random.default_rng(0).uniform(-1, 1, (8, venv.num_envs, 2)).astype(np.float32)
        k = [0]

        def step():
            venv.step(bank[k[0] % 8])
            k[0] += 1
        return step
    return make


def _loop(sc, count: int):
    def make():
        sim = CoverageSimLoop(sc, count)
        rngs = [np.random.default_rng(b) for b in range(count)]
        sim.reset(rngs)
        actions = np.random.default_rng(0).uniform(-1, 1, (count, sc.n_robots, 2))

        def step():
            if sim.step(actions)[2].any():
                sim.reset(rngs)
        return step
    return make


MAKERS = {"ParallelEnv.step": _parallel_env, "Gymnasium env step": _gym_env,
          "CoverageVectorEnv (make_vec)": _vector_env, "SB3 adapter": _sb3_adapter,
          "CoverageSimLoop (per-world)": _loop}


def soak(steps: int, every: int) -> dict:
    """``steps`` ParallelEnv steps with resets; RSS every ``every`` steps; NaN / inf checked."""
    env = tocc_env.parallel_env("paper", horizon=6.0)   # 600 steps per episode
    agents = env.possible_agents
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    curve, bad, resets = [(0, _status_kb("VmRSS") / 1024)], 0, 0
    t0 = time.perf_counter()
    for start in range(0, steps, every):
        block = rng.uniform(-1, 1, (every, len(agents), 2)).astype(np.float32)
        for k in range(every):
            if not env.agents:
                env.reset()
                resets += 1
            obs, rew, *_ = env.step({a: block[k, i] for i, a in enumerate(agents)})
            for a in agents:
                if not (np.isfinite(obs[a]).all() and np.isfinite(rew[a])):
                    bad += 1
        curve.append((start + every, _status_kb("VmRSS") / 1024))
    seconds = time.perf_counter() - t0
    settled = curve[1][1]   # after the first block: caches, compiled code, arena warm
    return {"steps": steps, "every": every, "resets": resets, "nonfinite_steps": bad,
            "seconds": seconds, "rss_mb": curve,
            "growth_after_first_block_mb": curve[-1][1] - settled,
            "range_after_first_block_mb": max(r for _, r in curve[1:]) - min(r for _, r in curve[1:])}


# ---- reporting ----------------------------------------------------------------------------------
def _table(rows: list[Row], numpy_seconds: float) -> str:
    lines = [("| what | B | frame_skip | time per step | agent-steps/s (best) | per world ÷ "
              "numpy partition | RSS growth | traced peak |"),
             "|---|---:|---:|---:|---:|---:|---:|---:|",
             (f"| numpy broadcasting partition (reference) | 1 | – | {numpy_seconds * 1e6:.0f} µs "
              "| – | 1 | – | – |")]
    for r in rows:
        lines.append(f"| {r.name} | {r.worlds} | {r.frame_skip} | {r.seconds_per_step * 1e3:.3f} ms"
                     f" | {r.agent_steps_per_s:,.0f} ({r.best_agent_steps_per_s:,.0f}) "
                     f"| {r.ratio_to_numpy:.3f} | {r.rss_mb:.1f} MB | {r.traced_mb:.2f} MB |")
    return "\n".join(lines)


def _plot(rows: list[Row], soak_result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, fs, style in (("SB3 adapter", 10, "o-"), ("SB3 adapter", 1, "s--"),
                            ("CoverageSimLoop (per-world)", 10, "x:")):
        pts = sorted((r.worlds, r.agent_steps_per_s) for r in rows
                     if r.name == name and r.frame_skip == fs)
        if pts:
            ax.plot(*zip(*pts), style, label=f"{name}, frame_skip={fs}")
    ax.axhline(TARGET, color="grey", lw=0.8, ls="--", label="target at B = 256")
    ax.set(xscale="log", yscale="log", xlabel="worlds B", ylabel="agent-steps / s",
           title="paper preset, N = 4, 100² grid")
    ax.legend(fontsize=8)
    steps, rss = zip(*soak_result["rss_mb"])
    bx.plot(np.array(steps) / 1e6, rss, ".-")
    bx.set(xlabel="ParallelEnv steps (millions)", ylabel="RSS, MB",
           title=f"soak: {soak_result['resets']} resets, "
                 f"{soak_result['nonfinite_steps']} non-finite steps")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced version, well under a minute")
    ap.add_argument("--out", type=Path, default=Path("."), help="folder for the .md/.json/.png")
    ap.add_argument("--threads", type=int, help="numba threads (default: numba's)")
    ap.add_argument("--memory-of", nargs=3, metavar=("KIND", "B", "FRAME_SKIP"),
                    help=argparse.SUPPRESS)   # the child of _memory_in_child
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    if args.memory_of:
        kind, count, frame_skip = args.memory_of[0], int(args.memory_of[1]), int(args.memory_of[2])
        sc = scenarios.paper(frame_skip=frame_skip)
        # Loads numba's code and lazy imports; a tiny grid leaves little freed heap to reuse.
        warm = MAKERS[kind](sc.replace(resolution=8), 1)()
        warm()
        del warm
        print(json.dumps(_memory(MAKERS[kind](sc, count))))
        return
    seconds, repeats = (0.15, 2) if args.quick else (1.0, 3)
    soak_steps, soak_every = (20_000, 2_000) if args.quick else (1_000_000, 50_000)
    args.out.mkdir(parents=True, exist_ok=True)

    paper = scenarios.paper()
    training = scenarios.paper(frame_skip=10)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, paper.side, (paper.n_robots, 2))
    dens = paper.risk.grid(3.0)
    numpy_seconds = timed_steps(
        lambda: partition_numpy(pos, paper.speeds_array, dens, paper.side), seconds, repeats)[0]

    def measure(kind: str, worlds: int, sc) -> Row:
        row = _measure(kind, worlds, sc, numpy_seconds=numpy_seconds, seconds=seconds,
                       repeats=repeats, fresh=not args.quick)
        print(f"{kind:30s} B={worlds:4d} fs={sc.frame_skip:2d} {row.seconds_per_step * 1e3:9.3f} ms"
              f" {row.agent_steps_per_s:12,.0f} agent-steps/s (best "
              f"{row.best_agent_steps_per_s:,.0f})  RSS +{row.rss_mb:.1f} MB"
              f"  traced {row.traced_mb:.2f} MB", flush=True)
        return row

    rows = [measure("ParallelEnv.step", 1, paper), measure("Gymnasium env step", 1, paper),
            measure("CoverageVectorEnv (make_vec)", WORLDS[-1], paper)]
    for sc in (training, paper):
        rows.extend(measure("SB3 adapter", count, sc) for count in WORLDS)
    rows.extend(measure("CoverageSimLoop (per-world)", count, training) for count in WORLDS)
    print(f"soak: {soak_steps:,} ParallelEnv steps ...", flush=True)
    soaked = soak(soak_steps, soak_every)

    best = next(r for r in rows if r.name == "SB3 adapter" and r.worlds == WORLDS[-1]
                and r.frame_skip == 10)
    loop = next(r for r in rows if r.name.startswith("CoverageSimLoop") and r.worlds == WORLDS[-1])
    header = (f"Paper preset (N = 4, 100² grid), {platform.processor() or platform.machine()}, "
              f"{numba.get_num_threads()} numba threads, {'quick' if args.quick else 'full'} run. "
              f"SB3 adapter at B = {WORLDS[-1]}, frame_skip 10: "
              f"{best.agent_steps_per_s:,.0f} agent-steps/s at the median, "
              f"{best.best_agent_steps_per_s:,.0f} at the best repeat (target {TARGET:,}); "
              f"{best.agent_steps_per_s / loop.agent_steps_per_s:.1f}× the per-world loop. Times "
              f"are medians of {repeats} repeats; the table's ratio is per world and per step.")
    curve = ", ".join(f"{s // 1000}k: {r:.1f}" for s, r in soaked["rss_mb"])
    soak_md = (f"Soak: {soaked['steps']:,} ParallelEnv steps, {soaked['resets']} resets, "
               f"{soaked['seconds']:.0f} s, {soaked['nonfinite_steps']} steps with a non-finite "
               f"observation or reward. RSS after the first block changed by "
               f"{soaked['growth_after_first_block_mb']:+.2f} MB (range "
               f"{soaked['range_after_first_block_mb']:.2f} MB). RSS (MB) by step: {curve}.")
    text = "\n\n".join([header, _table(rows, numpy_seconds), soak_md]) + "\n"
    (args.out / "bench_scale.md").write_text(text)
    (args.out / "bench_scale.json").write_text(json.dumps(
        {"numpy_partition_seconds": numpy_seconds, "threads": numba.get_num_threads(),
         "quick": args.quick, "rows": [asdict(r) for r in rows], "soak": soaked}, indent=1))
    _plot(rows, soaked, args.out / "bench_scale.png")
    print(text)


if __name__ == "__main__":
    main()

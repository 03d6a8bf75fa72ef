"""``tocc room``: where the room to learn is, how far a policy's H_t sits above the best
configurations of its robots that can be found.

For each (scenario, start) the policy's episode is run (no accidents). Every ``--every`` seconds of
it, with the density frozen at that instant and the robots free to stand anywhere (teleported,
no transit paid), two configurations are compared with the policy's own:

- **basin**: the local optimum of the basin the policy is in, the generalized Lloyd map
  p ← C(p) run from the policy's positions. H_t never increases along it (each robot moves to
  its cell's centroid, then the cells are re-drawn), so it is at most the policy's H_t;
- **best**: the best of the basin and ``--restarts`` local optima reached by the same map from
  uniform random positions.

The policy's H_t minus *basin* is what better tracking could still take; *basin* minus *best* is
what a better choice of basin could take. *Best* is the H_t of a team that could teleport to the
best optimum found at every instant: no policy that flies gets below it if the restarts find
the global optimum, so over the first seconds from a spread-out start it is far out of reach.
The table gives each ratio summed over the starts of every scenario and over all rows, for
the whole episode and for t < ``--settled`` and t ≥ ``--settled`` separately.

Outputs in ``--out``: ``results.json`` (one row per (scenario, start), with the sampled series;
a rerun reuses rows computed with the same arguments), ``table.md`` and ``room.png``
(best / policy over time, one line per scenario). Convex scenarios only: with obstacles the
optima would have to follow geodesic descent points.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import time
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark import positive_arg
from agents.benchmark_cells import build_policy, check_policy_names, scenario_by_name
from agents.benchmark_run import execute, load_rows, write_atomic
from tocc_env.partition import lloyd_batch, partition_batch
from tocc_env.scenario import Scenario

DEFAULT_OUT = "results/room"
# What a row depends on besides its scenario and start: rows computed otherwise are not reused.
_KEYS = {"policy": "policy", "every": "every", "restarts": "restarts", "iterations": "iterations",
         "restart_seed": "seed"}   # the row's key: the argument's name


def lloyd_optima(scenario: Scenario, starts: np.ndarray, t: float, iterations: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(R, N, 2) positions and (R,) H_t after ``iterations`` steps of the generalized Lloyd map
    from each of R starts (R, N, 2), on the scenario's grid of the density frozen at ``t``."""
    starts = np.asarray(starts, dtype=float)
    grid = scenario.risk.grid(t)
    dens = np.ascontiguousarray(np.broadcast_to(grid, (len(starts), *grid.shape)))
    speeds = np.broadcast_to(scenario.speeds_array, starts.shape[:2]).copy()
    x = lloyd_batch(starts, speeds, dens, scenario.side, iterations)
    return x, partition_batch(x, speeds, dens, scenario.side).time_cost


def room_row(job: tuple[str, int, dict[str, Any]]) -> dict[str, Any]:
    """One (scenario, start): the policy's H_t, its basin's optimum and the best optimum found, at
    every ``every`` seconds of its episode (see the module doc)."""
    import tocc_env
    from tocc_env.rollout import run_episode
    name, start, opts = job
    _, scenario = scenario_by_name(name)
    scenario = scenario.replace(accident_rate=0.0)
    env = tocc_env.parallel_env(scenario)
    episode = run_episode(env, build_policy(opts["policy"], scenario), seed=start)
    env.close()
    # Its own generator per row, so a row does not depend on which others run or in what order.
    rng = np.random.default_rng([opts["restart_seed"], start, zlib.crc32(name.encode())])
    stride = max(1, round(opts["every"] / scenario.step_period))
    steps = np.arange(0, episode.steps + 1, stride)
    basin, best = [], []
    for k in steps:
        t = float(episode.times[k])
        starts = np.concatenate([episode.positions[k][None],
                                 rng.uniform(0.0, scenario.side,
                                             (opts["restarts"], scenario.n_robots, 2))])
        _, cost = lloyd_optima(scenario, starts, t, opts["iterations"])
        basin.append(float(cost[0]))
        best.append(float(cost.min()))
    return {"scenario": name, "seed": start, "n_robots": scenario.n_robots, **opts,
            "mean_time_cost": episode.mean_time_cost,
            "time": episode.times[steps].round(6).tolist(),
            "policy_time_cost": episode.time_cost[steps].tolist(),
            "basin_time_cost": basin, "best_time_cost": best}


def _sums(rows: Sequence[dict[str, Any]], settled: float) -> dict[str, float]:
    """``{part}_{series}`` sums over the rows, for the parts all / early / late of each episode
    and the series policy / basin / best."""
    out: dict[str, float] = {}
    for r in rows:
        t = np.asarray(r["time"])
        for part, keep in (("all", t >= 0), ("early", t < settled), ("late", t >= settled)):
            for key in ("policy", "basin", "best"):
                # The part's share of the samples: the parts of an episode add up to it.
                value = float(np.asarray(r[f"{key}_time_cost"])[keep].sum()) / len(t)
                out[f"{part}_{key}"] = out.get(f"{part}_{key}", 0.0) + value
    return out


def _by_scenario(rows: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["scenario"], []).append(r)
    return groups


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.3f}" if b > 0 else "–"


def room_table(rows: Sequence[dict[str, Any]], settled: float) -> str:
    """The markdown table: per scenario (its starts summed) and over all rows, the policy's
    episode-mean H_t (every step), and from the sampled instants basin / policy and best / policy
    (whole episode, then before and after ``settled`` s)."""
    policy = rows[0]["policy"] if rows else "policy"
    head = (f"| scenario | robots | starts | {policy}: mean H_t (Σ) | basin optimum ×{policy} "
            f"| best found ×{policy} | best ×, t < {settled:g} s | best ×, t ≥ {settled:g} s |")
    lines = [head, "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, part in [*_by_scenario(rows).items(), ("**all**", list(rows))]:
        s = _sums(part, settled)
        robots = ("" if label == "**all**" else str(part[0]["n_robots"]))
        mean = sum(r["mean_time_cost"] for r in part)
        lines.append(f"| {label} | {robots} | {len(part)} | {mean:.0f} | "
                     f"{_ratio(s['all_basin'], s['all_policy'])} | "
                     f"**{_ratio(s['all_best'], s['all_policy'])}** | "
                     f"{_ratio(s['early_best'], s['early_policy'])} | "
                     f"{_ratio(s['late_best'], s['late_policy'])} |")
    return "\n".join(lines) + "\n"


def room_figure(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """best / policy H_t over time, per scenario (its starts summed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 4.0), dpi=120)
    for name, part in _by_scenario(rows).items():
        n = min(len(r["time"]) for r in part)
        best = np.sum([r["best_time_cost"][:n] for r in part], axis=0)
        own = np.sum([r["policy_time_cost"][:n] for r in part], axis=0)
        ax.plot(part[0]["time"][:n], best / own, lw=1.2, label=f"{name} ({part[0]['n_robots']})")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set(xlabel="t (s)", ylabel=f"best found / {rows[0]['policy']}  (H_t)",
           title="Room left at each instant (density frozen, robots teleported)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", nargs="+", default=["paper"], metavar="NAME",
                   help="convex scenarios: paper, randomized-<seed>[-n<N>] (default paper)")
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(1000, 1010)), metavar="SEED",
                   help="start seeds (default 1000–1009, the benchmark's held-out starts)")
    p.add_argument("--policy", default="greedy",
                   help="whose episodes to measure: a baseline or a shipped agent (default greedy)")
    p.add_argument("--every", type=positive_arg(float), default=1.0, metavar="S",
                   help="s between the instants measured (default 1)")
    p.add_argument("--restarts", type=int, default=32,
                   help="random-restart local optima per instant (default 32)")
    p.add_argument("--iterations", type=positive_arg(int), default=80,
                   help="steps of the Lloyd map from each start (default 80)")
    p.add_argument("--settled", type=float, default=10.0, metavar="S",
                   help="the table splits the episode before and after this time (default 10 s)")
    p.add_argument("--seed", type=int, default=0, help="of the restarts' random starts (default 0)")
    p.add_argument("--workers", type=positive_arg(int), default=min(2, os.cpu_count() or 1))
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT),
                   help=f"output folder; rows there computed with the same arguments are reused "
                        f"(default {DEFAULT_OUT})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> list[tuple[str, int]]:
    """The (scenario, start) pairs to measure; ``ValueError`` naming a bad argument."""
    if args.restarts < 0:
        raise ValueError(f"--restarts must be ≥ 0, got {args.restarts}")
    if not args.settled >= 0:
        raise ValueError(f"--settled must be a time ≥ 0 s, got {args.settled}")
    if len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"--seeds must be distinct, got {args.seeds}")
    check_policy_names([args.policy])
    for name in args.scenarios:
        _, scenario = scenario_by_name(name)
        if scenario.geodesic:
            raise ValueError(f"scenario {name!r} has obstacles or a non-convex area; tocc room "
                             "measures convex scenarios only (paper, randomized-<seed>[-n<N>])")
        if scenario.may_fail:
            raise ValueError(f"scenario {name!r} has robot failures; tocc room compares whole "
                             "teams, so it measures scenarios without failures only")
    return [(name, seed) for name in args.scenarios for seed in args.seeds]


def _same(row: dict[str, Any], opts: dict[str, Any]) -> bool:
    """Whether a saved row was computed with these arguments."""
    return all(row.get(key) == value for key, value in opts.items())


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm
    begin = time.perf_counter()
    try:
        cells = _check(args)
        old = load_rows(args.out / "results.json")
    except ValueError as exc:
        print(f"tocc room: error: {exc}", file=sys.stderr)
        return 2
    opts = {key: getattr(args, name) for key, name in _KEYS.items()}
    done = {(r["scenario"], r["seed"]): r for r in old if _same(r, opts)}
    todo = [c for c in cells if c not in done]
    args.out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(todo), desc="room", unit="episode", disable=args.no_progress)
    failed = 0
    for (name, seed, _), row, error in execute(room_row, [(n, s, opts) for n, s in todo],
                                            args.workers):
        bar.update()
        if row is None:
            failed += 1
            tqdm.write(f"error: {name} seed {seed}: {error}", file=sys.stderr)
            continue
        done[(name, seed)] = row
        # Written after every row, so an interrupted run resumes where it stopped; rows of other
        # scenarios, starts or arguments stay in the file.
        write_atomic(args.out / "results.json", json.dumps(
            [r for r in old if not ((r["scenario"], r["seed"]) in cells and _same(r, opts))]
            + [done[c] for c in cells if c in done],
            indent=1))
    bar.close()
    rows = [done[c] for c in cells if c in done]
    if rows:
        table = room_table(rows, args.settled)
        write_atomic(args.out / "table.md", table)
        room_figure(rows, args.out / "room.png")
        print(table)
    print(f"{len(todo) - failed} episode(s) measured, {len(cells) - len(todo)} reused, {failed} "
          f"failed in {time.perf_counter() - begin:.0f} s; files in {args.out}")
    return 1 if failed else 0

"""Running benchmark cells: one episode per cell, in worker processes, resumable.

Each finished cell's row is added to ``results.json``, which is rewritten atomically after every
cell, so an interrupted run loses at most the episodes in flight and a rerun skips every finished
cell whose ``config`` hash is unchanged (rows computed under other settings are recomputed and
replaced).
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import tocc_env
from agents.benchmark_cells import SCENARIO_CHANGES, Cell, build_policy, has_robot_fields
from agents.recovery import failure_recovery
from tocc_env._io import atomic_write
from tocc_env.incidents import summarize
from tocc_env.policy import Policy, StillPolicy
from tocc_env.rollout import Episode, run_episode
from tocc_env.scenarios import paper

TRACE_POINTS = 120
_T = TypeVar("_T")
_R = TypeVar("_R")


# ---- one episode -------------------------------------------------------------------------------
_policy_cache: dict[str, Policy] = {}


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def observation_options(policy: Policy) -> dict[str, int | bool]:
    """Env options for a policy that carries its ObservationLayout (a learned agent reads vectors of
    the layout it was trained on); analytic policies take the env's default observations."""
    layout = getattr(policy, "layout", None)
    if layout is None:
        return {}
    options: dict[str, int | bool] = {"n_neighbors": layout.n_neighbors,
                                      "risk_patch": layout.patch}
    if layout.risk_map:
        options["risk_map"] = layout.risk_map
    if layout.risk_rate:
        options["risk_rate"] = True
    return options


def cell_policy(cell: Cell) -> Policy:
    """The cell's policy, built once per config in each process."""
    policy = _policy_cache.get(cell.config)
    if policy is None:
        if len(_policy_cache) >= 8:   # the cells of one (policy, scenario) come together
            _policy_cache.clear()
        policy = _policy_cache[cell.config] = build_policy(cell.policy, cell.scenario,
                                                           trust=cell.trust)
    return policy


class PolicyRefused(Exception):
    """A policy that cannot act on a real-robot scenario (the planner on failures): its cells are
    left out with a note, not counted as failures."""


def robot_columns(ep: Episode, cell: Cell) -> dict[str, Any]:
    """The row entries of a real-robot scenario: ``collision_steps`` (steps after which ≥ 1 pair
    of robots overlaps), ``min_separation`` (the episode's least clearance after a step, m; None
    without a radius), ``unsolved_filter_steps`` and ``filtered_steps`` (barrier filter); with
    failures also ``failure_time``, ``failure_jump`` and ``recovery_time`` (see
    :func:`agents.recovery.failure_recovery`; None when no robot failed in the episode, and for
    accident episodes, where dispatched robots leave the partition too)."""
    sc = cell.scenario
    sized = sc.robot_radius > 0 and ep.steps > 0
    out: dict[str, Any] = {
        "collision_steps": int((ep.collisions[1:] > 0).sum()) if sized else 0,
        "min_separation": float(ep.min_separation[1:].min()) if sized else None,
        "unsolved_filter_steps": ep.unsolved_filter_steps, "filtered_steps": ep.filtered_steps,
    }
    if sc.may_fail:
        failed = bool((ep.failure_times <= ep.times[-1]).any())
        recovery = (failure_recovery(ep, sc) if failed and sc.accident_rate == 0 else None)
        out["failure_time"] = (float(ep.failure_times.min()) if failed else None)
        out["failure_jump"] = None if recovery is None else recovery["jump"]
        out["recovery_time"] = None if recovery is None else recovery["recovery_time"]
    return out


def run_cell(cell: Cell) -> dict[str, Any]:
    """Run one cell and return its row (JSON-safe). A policy that refuses a real-robot scenario
    (``ValueError`` when built for it) raises :class:`PolicyRefused`."""
    robots = has_robot_fields(cell.scenario)
    walls = cell.scenario.geodesic
    try:
        policy = cell_policy(cell)
    except ValueError as exc:
        if not (robots or walls):
            raise
        raise PolicyRefused(f"{cell.policy} refuses {cell.scenario_name}: {exc}") from exc
    env = tocc_env.parallel_env(cell.scenario, **observation_options(policy))
    ep = run_episode(env, policy, seed=cell.seed)
    env.close()
    stride = max(1, ep.steps // TRACE_POINTS)
    accidents = summarize(ep.accident_log)
    row = {
        "policy": cell.policy, "scenario": cell.scenario_name, "group": cell.group,
        "seed": cell.seed, "config": cell.config, "n_robots": cell.scenario.n_robots,
        "horizon": cell.scenario.horizon, "accident_rate": cell.scenario.accident_rate,
        "saturate": cell.scenario.saturate, "control_period": float(policy.control_period),
        "privileged": bool(getattr(policy, "privileged", False)),
        "mean_time_cost": ep.mean_time_cost, "final_time_cost": ep.final_time_cost,
        "rms_response_time": ep.rms_response_time, "control_effort": ep.control_effort,
        "ms_per_step": 1e3 * (ep.policy_seconds + ep.env_seconds) / ep.steps,
        "policy_ms_per_step": 1e3 * ep.policy_seconds / ep.steps,
        "accidents": accidents["count"], "accidents_reached": accidents["resolved"],
        "response_time_mean": _finite_or_none(accidents["mean"]),
        "response_time_p95": _finite_or_none(accidents["p95"]),
        "response_time_max": _finite_or_none(accidents["worst"]),
        "accident_log": [a.to_dict() for a in ep.accident_log],
        "trace_time": ep.times[::stride].round(4).tolist(),
        "trace_time_cost": ep.time_cost[::stride].round(3).tolist(),
    }
    if robots:   # rows of ideal-point scenarios stay as they were
        row.update(robot_columns(ep, cell))
    if walls:
        # Steps after which a robot stood outside free space (in an obstacle or off the area).
        outside = ~cell.scenario.free_space.contains(ep.positions[1:])
        row["blocked_steps"] = int(outside.any(axis=1).sum())
    return row


def _warm_up() -> None:
    """Load the compiled kernels before any episode is timed (the first call reads numba's cache)."""
    env = tocc_env.parallel_env(paper(horizon=0.01))
    obs, _ = env.reset(seed=0)
    env.step(StillPolicy(env.scenario)(obs))


def _exit_with(parent: int) -> None:
    # A pool worker blocks on a queue whose pipe it holds both ends of, so it never sees a parent
    # that was killed: it would wait, orphaned, until the machine stops.
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def init_worker() -> None:
    threading.Thread(target=_exit_with, args=(os.getppid(),), daemon=True).start()
    # Workers already split the cores between them: one thread each for numba and for torch (which
    # reads OMP_NUM_THREADS when an agent first imports it).
    os.environ["OMP_NUM_THREADS"] = "1"
    import numba
    numba.set_num_threads(1)
    _warm_up()


def execute(job: Callable[[_T], _R], items: Sequence[_T], workers: int
            ) -> Iterator[tuple[_T, _R | None, str]]:
    """Run ``job`` on each item (in ``workers`` processes when > 1), yielding (item, result or
    None, error) as each finishes; a failing item is reported, not raised, so the others still
    run. ``job`` must be a module-level function (it is pickled to the workers)."""
    if workers <= 1:
        if items:
            _warm_up()
        for item in items:
            try:
                yield item, job(item), ""
            except Exception as exc:  # noqa: BLE001 - reported per item, the run goes on
                yield item, None, f"{type(exc).__name__}: {exc}"
        return
    import multiprocessing

    # spawn, not fork: numba's and torch's thread pools are not fork-safe.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=init_worker) as pool:
        todo = iter(items)
        running: dict[Future, _T] = {}
        # Keep only a few items queued so the written results follow the order of the items.
        for item in todo:
            running[pool.submit(job, item)] = item
            if len(running) >= 2 * workers:
                break
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                item = running.pop(fut)
                exc = fut.exception()
                yield item, (None if exc else fut.result()), (
                    f"{type(exc).__name__}: {exc}" if exc else "")
                nxt = next(todo, None)
                if nxt is not None:
                    running[pool.submit(job, nxt)] = nxt


# ---- results file ------------------------------------------------------------------------------
def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` so readers see the old file or the new one, never a torn one."""
    with atomic_write(path, "wb") as fh:
        fh.write(data.encode() if isinstance(data, str) else data)


def load_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a results file ([] when there is none)."""
    if not path.exists():
        return []
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not a benchmark results file ({exc}); delete it or choose "
                         f"another --out") from None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ValueError(f"{path} is not a benchmark results file (a JSON list of rows expected); "
                         f"delete it or choose another --out")
    return rows


def _row_key(row: dict[str, Any]) -> tuple[str, str, int]:
    return (row["policy"], row["scenario"], int(row["seed"]))


# ---- the run -----------------------------------------------------------------------------------
@dataclass
class BenchmarkResult:
    """What a benchmark run produced: ``rows`` of the requested cells (finished ones), how many
    were computed now or reused, the cells that failed with their error, and the files written;
    ``skipped``: the cells a policy refused (a real-robot scenario it cannot act on), with why."""

    rows: list[dict[str, Any]]
    computed: int
    reused: int
    failures: list[tuple[tuple[str, str, int], str]] = field(default_factory=list)
    table: str = ""
    files: dict[str, Path] = field(default_factory=dict)
    skipped: list[tuple[tuple[str, str, int], str]] = field(default_factory=list)


def check_buildable(cells: Sequence[Cell]) -> None:
    """Build each cell policy once on the paper scenario, so a policy that cannot be built (a
    missing extra, a checkpoint that does not fit) stops the run before any episode: ``ValueError``
    naming the policy and the cause."""
    for cell in {c.policy: c for c in cells}.values():
        try:
            build_policy(cell.policy, paper(**SCENARIO_CHANGES.get(cell.policy, {})),
                         trust=cell.trust)
        except Exception as exc:  # whatever stops the build stops the run, before any episode
            raise ValueError(f"policy {cell.policy!r} cannot be built: "
                             f"{type(exc).__name__}: {exc}") from exc


def run_cells(cells: Sequence[Cell], results_path: Path, *, workers: int = 1,
              progress: bool = True) -> BenchmarkResult:
    """Run the cells not already finished in ``results_path`` (same key and config), adding each
    row to the file as it finishes; the result's rows follow the order of ``cells``."""
    from tqdm import tqdm

    wanted = {c.key: c.config for c in cells}
    # Rows of cells not asked for now are kept untouched; rows of requested cells computed under
    # another config are stale and dropped, so the file holds one row per (policy, scenario, seed).
    kept = [r for r in load_rows(results_path)
            if wanted.get(_row_key(r), r.get("config")) == r.get("config")]
    done = {_row_key(r) for r in kept if _row_key(r) in wanted}
    pending = [c for c in cells if c.key not in done]
    check_buildable(pending)
    result = BenchmarkResult(rows=[], computed=0, reused=len(done))
    rows_by_key = {_row_key(r): r for r in kept}
    bar = tqdm(total=len(pending), desc="benchmark", unit="episode", disable=not progress,
               dynamic_ncols=True)
    with bar:
        for cell, row, error in execute(run_cell, pending, workers):
            bar.set_postfix_str(f"{cell.policy} · {cell.scenario_name} · seed {cell.seed}")
            bar.update()
            if row is None and error.startswith(f"{PolicyRefused.__name__}: "):
                result.skipped.append((cell.key, error))
                if not any(k[:2] == cell.key[:2] for k, _ in result.skipped[:-1]):
                    tqdm.write(f"note: left out: {error.partition(': ')[2]}", file=sys.stderr)
                continue
            if row is None:
                result.failures.append((cell.key, error))
                tqdm.write(f"error: {cell.policy} on {cell.scenario_name} seed {cell.seed}: {error}",
                           file=sys.stderr)
                continue
            rows_by_key[cell.key] = row
            result.computed += 1
            write_atomic(results_path, json.dumps(list(rows_by_key.values()), indent=1))
    if not pending:
        # Nothing ran, but stale rows may have been dropped: the file must still match.
        write_atomic(results_path, json.dumps(list(rows_by_key.values()), indent=1))
    result.rows = [rows_by_key[c.key] for c in cells if c.key in rows_by_key]
    return result

"""``tocc benchmark``: every policy on the paper's scenario and on held-out randomized scenarios.

A *cell* is one episode: (policy, scenario, start seed). Each finished cell's row is added to
``OUT/results.json``, which is rewritten atomically (temp file + ``os.replace``) after every cell, so
an interrupted run loses at most the episodes in flight and a rerun skips every finished cell. A
row's ``config`` hash covers the policy name and the full scenario (horizon, grid, accident rate …),
so rows computed under other settings are never reused: they are recomputed and replaced.

Two kinds of episodes, because accidents perturb H_t:

- accident-free episodes give the phase-1 columns (H_t averaged over the episode, H_t at the end,
  RMS response time sqrt(H_t/M), control effort, wall time per step);
- episodes of the same scenarios and start seeds with ``accident_rate`` > 0 give the phase-2
  columns (response time mean, p95 and worst over all accidents of a scenario group).

Outputs in ``OUT``: ``results.json`` (one row per cell, with a thinned H_t trace), ``results.csv``
(the same rows without the lists), ``table.md`` (mean ± std per policy and scenario group, ratio to
fixed-time), ``time_cost.png`` (H_t over time per policy on the paper scenario); the table is also
printed. Held-out scenarios are ``randomized(seed)`` with seeds from ``HELDOUT_SEED_BASE`` up,
which training must never draw.
"""

from __future__ import annotations

import argparse
import csv
import functools
import hashlib
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tocc_env
from tocc_env._io import atomic_write
from tocc_env.incidents import Accident, summarize
from tocc_env.policy import Policy, RandomPolicy, StillPolicy
from tocc_env.rollout import run_episode
from tocc_env.scenario import Scenario
from tocc_env.scenarios import paper, randomized

HELDOUT_SEED_BASE = 10_000
ANALYTIC_POLICIES = ("random", "still", "lloyd", "fixed_time", "greedy")
REFERENCE_POLICY = "fixed_time"
# The paper-mode fixed-time controller is unsaturated (inputs of hundreds of m/s); it can only run
# where the env lets robots exceed v_i, so its rows are a different physical system (marked so).
_SCENARIO_CHANGES: dict[str, dict[str, Any]] = {"fixed_time_paper": {"saturate": False}}
# Bump when a row's content changes meaning, so old results files are recomputed, not reused.
ROW_FORMAT = 1
TRACE_POINTS = 120
DEFAULT_EPISODES = 4
DEFAULT_HELDOUT = 4
DEFAULT_ACCIDENT_RATE = 0.2
DEFAULT_OUT = "results/benchmark"
ACCIDENT_SUFFIX = "+accidents"
_SUMMARY_KEYS = ("mean_time_cost", "final_time_cost", "rms_response_time", "control_effort",
                 "ms_per_step")


# ---- what to run -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One episode to run: ``policy`` on ``scenario`` (already modified) from ``seed``."""

    policy: str
    scenario_name: str
    group: str
    scenario: Scenario
    seed: int
    model: str = ""   # fingerprint of a shipped agent's files: a retrained model is a new config

    @property
    def config(self) -> str:
        """Hash of everything that determines the row except the seed (the policy cache key too)."""
        body = json.dumps({"policy": self.policy, "scenario": self.scenario.to_dict(),
                           "model": self.model, "format": ROW_FORMAT}, sort_keys=True, default=str)
        return hashlib.sha256(body.encode()).hexdigest()[:12]

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.policy, self.scenario_name, self.seed)


def scenario_by_name(name: str) -> tuple[str, Scenario]:
    """``"paper"`` or ``"randomized-<seed>"`` → (scenario group, scenario)."""
    if name == "paper":
        return "paper", paper()
    prefix = "randomized-"
    if name.startswith(prefix) and name[len(prefix):].isdigit():
        seed = int(name[len(prefix):])
        group = "held-out" if seed >= HELDOUT_SEED_BASE else "randomized"
        return group, randomized(seed)
    raise ValueError(f"unknown benchmark scenario {name!r}: use 'paper' or 'randomized-<seed>' "
                     f"(held-out seeds are ≥ {HELDOUT_SEED_BASE})")


def default_scenarios(heldout: int = DEFAULT_HELDOUT) -> list[str]:
    """The paper's scenario and ``heldout`` held-out randomized scenarios."""
    if heldout < 0:
        raise ValueError(f"heldout must be ≥ 0, got {heldout}")
    return ["paper"] + [f"randomized-{HELDOUT_SEED_BASE + k}" for k in range(heldout)]


@functools.lru_cache(maxsize=1)
def _model_listing() -> tuple[tuple[str, ...], str]:
    """(shipped agent names, why there are none); the agents need the optional 'rl' extra."""
    try:
        from agents.policies import list_models
    except ImportError as exc:
        return (), f"{type(exc).__name__}: {exc}"
    return tuple(list_models()), ""


def default_policies() -> list[str]:
    """Every analytic baseline and every shipped agent."""
    models, why_none = _model_listing()
    if not models:
        print(f"note: no shipped agents benchmarked ({why_none or 'none in agents/models/'})",
              file=sys.stderr)
    return list(ANALYTIC_POLICIES) + list(models)


def model_fingerprint(name: str) -> str:
    """A hash of a shipped agent's card (it changes with every training run), else ""."""
    if name not in _model_listing()[0]:
        return ""
    from agents.policies import MODELS_DIR
    return hashlib.sha256((MODELS_DIR / f"{name}.json").read_bytes()).hexdigest()[:12]


def build_policy(name: str, scenario: Scenario) -> Policy:
    """A policy by name: tocc_env's ``random``/``still``, a shipped agent, or a baseline."""
    builtin: dict[str, Callable[[Scenario], Policy]] = {"random": RandomPolicy,
                                                          "still": StillPolicy}
    if name in builtin:
        return builtin[name](scenario)
    if name in _model_listing()[0]:
        from agents.policies import load_policy
        return load_policy(name, scenario)
    from baselines import make_policy
    return make_policy(name, scenario)


def make_cells(policies: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int], *,
               accident_rate: float = 0.0, overrides: dict[str, Any] | None = None) -> list[Cell]:
    """Every (policy, scenario, seed); with ``accident_rate`` > 0 each scenario also gets an
    accident variant ``<name>+accidents`` (same start seeds)."""
    if accident_rate < 0 or not math.isfinite(accident_rate):
        raise ValueError(f"accident_rate must be a finite rate ≥ 0 (1/s), got {accident_rate}")
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ValueError(f"seeds must be distinct and non-empty, got {list(seeds)}")
    variants: list[tuple[str, str, Scenario]] = []
    for name in scenarios:
        group, base = scenario_by_name(name)
        base = base.replace(**(overrides or {}))
        variants.append((name, group, base))
        if accident_rate > 0:
            variants.append((name + ACCIDENT_SUFFIX, group, base.replace(accident_rate=accident_rate)))
    models = {p: model_fingerprint(p) for p in policies}
    return [Cell(p, name, group, sc.replace(**_SCENARIO_CHANGES.get(p, {})), int(seed), models[p])
            for p in policies for name, group, sc in variants for seed in seeds]


# ---- one episode -------------------------------------------------------------------------------
_policy_cache: dict[str, Policy] = {}


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _observation_options(policy: Policy) -> dict[str, int]:
    """Env options for a policy that carries its ObservationLayout (a learned agent reads vectors of
    the layout it was trained on); analytic policies take the env's default observations."""
    layout = getattr(policy, "layout", None)
    if layout is None:
        return {}
    return {"n_neighbors": layout.n_neighbors, "risk_patch": layout.patch}


def run_cell(cell: Cell) -> dict[str, Any]:
    """Run one cell and return its row (JSON-safe)."""
    policy = _policy_cache.get(cell.config)
    if policy is None:
        if len(_policy_cache) >= 8:   # the cells of one (policy, scenario) come together
            _policy_cache.clear()
        policy = _policy_cache[cell.config] = build_policy(cell.policy, cell.scenario)
    env = tocc_env.parallel_env(cell.scenario, **_observation_options(policy))
    ep = run_episode(env, policy, seed=cell.seed)
    env.close()
    stride = max(1, ep.steps // TRACE_POINTS)
    accidents = summarize(ep.accident_log)
    return {
        "policy": cell.policy, "scenario": cell.scenario_name, "group": cell.group,
        "seed": cell.seed, "config": cell.config, "n_robots": cell.scenario.n_robots,
        "horizon": cell.scenario.horizon, "accident_rate": cell.scenario.accident_rate,
        "saturate": cell.scenario.saturate, "control_period": float(policy.control_period),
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


def _warm_up() -> None:
    """Load the compiled kernels before any episode is timed (the first call reads numba's cache)."""
    env = tocc_env.parallel_env(paper(horizon=0.01))
    obs, _ = env.reset(seed=0)
    env.step(StillPolicy(env.scenario)(obs))


def _init_worker() -> None:
    # Workers already split the cores between them: one thread each for numba and for torch (which
    # reads OMP_NUM_THREADS when an agent first imports it).
    os.environ["OMP_NUM_THREADS"] = "1"
    import numba
    numba.set_num_threads(1)
    _warm_up()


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
    were computed now or reused, the cells that failed with their error, and the files written."""

    rows: list[dict[str, Any]]
    computed: int
    reused: int
    failures: list[tuple[tuple[str, str, int], str]] = field(default_factory=list)
    table: str = ""
    files: dict[str, Path] = field(default_factory=dict)


def _checked_policies(policies: Sequence[str]) -> set[str]:
    """The policies that can be built, each tried once on the paper scenario; the others are
    dropped with a note (a missing optional piece must not stop the benchmark)."""
    usable = set()
    for name in policies:
        try:
            build_policy(name, paper(**_SCENARIO_CHANGES.get(name, {})))
        except Exception as exc:  # noqa: BLE001 - whatever stops the build, say it and go on
            print(f"note: skipping policy {name!r}: {type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        usable.add(name)
    return usable


def _execute(cells: list[Cell], workers: int) -> Iterator[tuple[Cell, dict[str, Any] | None, str]]:
    """Run cells (in ``workers`` processes when > 1), yielding (cell, row or None, error) as each
    finishes; a failing cell is reported, not raised, so the others still run."""
    if workers <= 1:
        if cells:
            _warm_up()
        for cell in cells:
            try:
                yield cell, run_cell(cell), ""
            except Exception as exc:  # noqa: BLE001 - reported per cell, the run goes on
                yield cell, None, f"{type(exc).__name__}: {exc}"
        return
    import multiprocessing

    # spawn, not fork: numba's and torch's thread pools are not fork-safe.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as pool:
        todo = iter(cells)
        running: dict[Future, Cell] = {}
        # Keep only a few cells queued so the written results follow the order of the cells.
        for cell in todo:
            running[pool.submit(run_cell, cell)] = cell
            if len(running) >= 2 * workers:
                break
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                cell = running.pop(fut)
                exc = fut.exception()
                yield cell, (None if exc else fut.result()), (
                    f"{type(exc).__name__}: {exc}" if exc else "")
                nxt = next(todo, None)
                if nxt is not None:
                    running[pool.submit(run_cell, nxt)] = nxt


def run_benchmark(policies: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int],
                  out: str | Path, *, accident_rate: float = DEFAULT_ACCIDENT_RATE,
                  overrides: dict[str, Any] | None = None, workers: int = 1,
                  progress: bool = True, plot: bool = True) -> BenchmarkResult:
    """Benchmark ``policies`` on ``scenarios`` (see :func:`scenario_by_name`) from each start seed.

    ``overrides`` are scenario fields applied to every scenario (e.g. ``{"horizon": 1.0}``);
    ``accident_rate`` > 0 adds the phase-2 accident episodes. Finished cells already in
    ``out/results.json`` with the same config are reused. Policies that cannot be built are
    skipped with a note; cells that fail are listed in ``failures`` and left out of the files.
    """
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.json"
    cells = make_cells(list(dict.fromkeys(policies)), scenarios, seeds,
                       accident_rate=accident_rate, overrides=overrides)
    wanted = {c.key: c.config for c in cells}
    # Rows of cells not asked for now are kept untouched; rows of requested cells computed under
    # another config are stale and dropped, so the file holds one row per (policy, scenario, seed).
    kept = [r for r in load_rows(results_path)
            if wanted.get(_row_key(r), r.get("config")) == r.get("config")]
    done = {_row_key(r) for r in kept if _row_key(r) in wanted}
    pending = [c for c in cells if c.key not in done]
    usable = _checked_policies(list(dict.fromkeys(c.policy for c in pending)))
    pending = [c for c in pending if c.policy in usable]
    result = BenchmarkResult(rows=[], computed=0, reused=len(done))
    rows_by_key = {_row_key(r): r for r in kept}
    bar = tqdm(total=len(pending), desc="benchmark", unit="episode", disable=not progress,
               dynamic_ncols=True)
    with bar:
        for cell, row, error in _execute(pending, workers):
            bar.set_postfix_str(f"{cell.policy} · {cell.scenario_name} · seed {cell.seed}")
            bar.update()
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
    result.files["json"] = results_path
    result.files["csv"] = out / "results.csv"
    write_atomic(result.files["csv"], rows_to_csv(result.rows))
    result.table = format_table(result.rows, accident_rate=accident_rate, workers=workers)
    result.files["table"] = out / "table.md"
    write_atomic(result.files["table"], result.table)
    if plot and any(r["scenario"] == "paper" for r in result.rows):
        result.files["plot"] = out / "time_cost.png"
        plot_time_cost(result.rows, result.files["plot"])
    return result


# ---- reports -----------------------------------------------------------------------------------
def rows_to_csv(rows: list[dict[str, Any]]) -> str:
    """The rows as CSV, without the per-episode lists (traces, response times)."""
    columns = [k for k in (rows[0] if rows else {}) if not isinstance(rows[0][k], list)]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _mean_std(values: Sequence[float], digits: int) -> str:
    if not values:
        return "—"
    arr = np.asarray(values, dtype=float)
    spread = arr.std(ddof=1) if len(arr) > 1 else 0.0
    return f"{arr.mean():.{digits}f} ± {spread:.{digits}f}"


def _digits(values: Sequence[float]) -> int:
    """Decimals that show about three significant figures of the typical value."""
    typical = float(np.median(np.abs(values))) if len(values) else 0.0
    return max(0, 2 - math.floor(math.log10(typical))) if typical > 0 else 2


def format_table(rows: list[dict[str, Any]], *, accident_rate: float, workers: int = 1) -> str:
    """The Markdown table: one section per scenario group, one line per policy."""
    phase1 = [r for r in rows if not r["scenario"].endswith(ACCIDENT_SUFFIX)]
    phase2 = [r for r in rows if r["scenario"].endswith(ACCIDENT_SUFFIX)]
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    groups = list(dict.fromkeys(r["group"] for r in rows))
    lines = ["# tocc benchmark", ""]
    for group in groups:
        g1 = [r for r in phase1 if r["group"] == group]
        g2 = [r for r in phase2 if r["group"] == group]
        scen = sorted({r["scenario"] for r in g1})
        seeds = sorted({r["seed"] for r in g1 + g2})
        lines += [f"## {group}: {len(scen)} scenario(s) × {len(seeds)} start seed(s)", "",
                  ("| policy | period s | n | H̄_t | H_t end | RMS resp. s | effort m/s | step ms | "
                   f"H̄_t / {REFERENCE_POLICY} | resp. mean s | resp. p95 s | resp. worst s |"),
                  "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        reference = {(r["scenario"], r["seed"]): r["mean_time_cost"] for r in g1
                     if r["policy"] == REFERENCE_POLICY}
        for policy in policies:
            mine = [r for r in g1 if r["policy"] == policy]
            accidents = [r for r in g2 if r["policy"] == policy]
            if not mine and not accidents:
                continue
            cols = [_mean_std([r[k] for r in mine], _digits([r[k] for r in g1]))
                    for k in _SUMMARY_KEYS]
            ratios = [r["mean_time_cost"] / reference[(r["scenario"], r["seed"])] for r in mine
                      if (r["scenario"], r["seed"]) in reference]
            pooled = summarize(Accident(**{**a, "position": tuple(a["position"])})
                               for r in accidents for a in r["accident_log"])
            response = [f"{pooled[k]:.2f}" if pooled["resolved"] else "—"
                        for k in ("mean", "p95", "worst")]
            periods = sorted({r["control_period"] for r in mine + accidents})
            label = policy + (" (unsaturated)" if any(not r["saturate"] for r in mine) else "")
            lines.append("| " + " | ".join([label, "/".join(f"{p:g}" for p in periods),
                                            str(len(mine)), *cols, _mean_std(ratios, 3),
                                            *response]) + " |")
        lines.append("")
    missing = sorted({p for p in policies
                      if not any(r["accidents_reached"] for r in phase2 if r["policy"] == p)})
    lines += [
        "Notes:",
        ("- H̄_t: the time cost H_t averaged over the episode's steps; H_t end: at the horizon; "
         "RMS resp.: sqrt(mean H_t / mean M), the RMS time to reach an accident drawn from ψ; "
         "effort: mean ‖u_i‖ over steps and robots; step ms: wall time per env step, policy + env "
         f"({workers} worker process(es) on this machine); period: how often the policy acts. "
         "Mean ± std over episodes."),
        (f"- H̄_t / {REFERENCE_POLICY}: the ratio paired by scenario and start seed (< 1 is "
         "better); held-out scenarios differ in team size and risk, so compare them through it."),
        (f"- held-out: randomized(seed) for seeds from {HELDOUT_SEED_BASE} up (2–16 robots), "
         "worlds that training does not draw."),
    ]
    if phase2:
        lines.append(
            "- resp.: response times over all accidents of the group, from separate episodes with "
            f"accident_rate = {accident_rate:g}/s (same scenarios and start seeds), because "
            "accidents perturb H_t; accidents not reached by the horizon are left out.")
        if missing:
            lines.append(f"- no accident was reached in the accident episodes of: {', '.join(missing)}.")
    return "\n".join(lines) + "\n"


def plot_time_cost(rows: list[dict[str, Any]], path: Path) -> None:
    """H_t over time per policy on the accident-free paper scenario: mean over seeds, ±1 std band."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, rel) = plt.subplots(1, 2, figsize=(12, 4.5), dpi=110)
    means: dict[str, np.ndarray] = {}
    for policy in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == policy and r["scenario"] == "paper"]
        if not mine:
            continue
        t = np.asarray(mine[0]["trace_time"])
        h = np.asarray([r["trace_time_cost"] for r in mine])
        mean, std = h.mean(axis=0), h.std(axis=0)
        means[policy] = mean
        (line,) = ax.plot(t, mean, lw=1.5, label=f"{policy} (n={len(mine)})")
        ax.fill_between(t, np.maximum(mean - std, 0.5 * mean), mean + std, color=line.get_color(),
                        alpha=0.2, lw=0)
    # Log scale: the analytic and learned policies differ by a few %, the floor policies by 2×.
    ax.set_yscale("log")
    ax.set(xlabel="t (s)", ylabel="H_t (log scale)", title="Time cost on the paper scenario "
           "(mean ± std over start seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    reference = means.get("fixed_time")
    if reference is not None:
        for policy, mean in means.items():
            if policy not in ("random", "still"):
                rel.plot(t, mean / reference, lw=1.5, label=policy,
                         color=ax.lines[list(means).index(policy)].get_color())
        rel.axhline(1.0, color="k", lw=0.8)
        rel.set(xlabel="t (s)", ylabel="mean H_t / fixed_time's", title="Relative to fixed-time "
                "(robust)")
        rel.grid(alpha=0.3)
        rel.legend(fontsize=8)
    else:
        rel.set_axis_off()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_atomic(path, buf.getvalue())


# ---- command line ------------------------------------------------------------------------------
def _positive(kind: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policies", nargs="+", metavar="NAME",
                        help="policies to run (default: " + ", ".join(ANALYTIC_POLICIES)
                        + " and every shipped agent; also fixed_time_paper)")
    parser.add_argument("--episodes", type=_positive(int), default=DEFAULT_EPISODES,
                        help=f"start seeds 0..E-1 per scenario (default {DEFAULT_EPISODES})")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                        help="explicit start seeds (overrides --episodes)")
    parser.add_argument("--heldout", type=int, default=DEFAULT_HELDOUT, metavar="K",
                        help=f"held-out randomized scenarios (default {DEFAULT_HELDOUT})")
    parser.add_argument("--scenarios", nargs="+", metavar="NAME",
                        help="explicit scenarios: paper, randomized-<seed> (overrides --heldout)")
    parser.add_argument("--accident-rate", type=float, default=DEFAULT_ACCIDENT_RATE, metavar="R",
                        help="accidents per second in the response-time episodes; 0 skips them "
                        f"(default {DEFAULT_ACCIDENT_RATE})")
    parser.add_argument("--horizon", type=_positive(float), metavar="S",
                        help="override every scenario's episode length, s (quick runs)")
    parser.add_argument("--workers", type=_positive(int), default=min(2, os.cpu_count() or 1),
                        help="episodes run in parallel processes (default: min(2, cores))")
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"output folder; finished cells there are reused (default {DEFAULT_OUT})")
    parser.add_argument("--no-plot", action="store_true", help="skip time_cost.png")


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    try:
        result = run_benchmark(
            args.policies or default_policies(),
            args.scenarios or default_scenarios(args.heldout),
            args.seeds if args.seeds else list(range(args.episodes)), args.out,
            accident_rate=args.accident_rate,
            overrides={"horizon": args.horizon} if args.horizon else None,
            workers=args.workers, plot=not args.no_plot)
    except ValueError as exc:
        print(f"tocc benchmark: error: {exc}", file=sys.stderr)
        return 2
    print(result.table)
    print(f"{result.computed} episode(s) run, {result.reused} reused, {len(result.failures)} "
          f"failed in {time.perf_counter() - start:.0f} s; files: "
          + ", ".join(str(p) for p in result.files.values()))
    return 1 if result.failures else 0

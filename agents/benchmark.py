"""``tocc benchmark``: every policy on the paper's scenario and on held-out randomized scenarios.

A *cell* is one episode: (policy, scenario, start seed). Each finished cell's row is added to
``OUT/results.json``, which is rewritten atomically (temp file + ``os.replace``) after every cell, so
an interrupted run loses at most the episodes in flight and a rerun skips every finished cell. A
row's ``config`` hash covers the policy name, the agent's files and the full scenario (horizon,
grid, accident rate …), so rows computed under other settings are never reused: they are
recomputed and replaced.

Two kinds of episodes, because accidents perturb H_t:

- accident-free episodes give the phase-1 columns (H_t averaged over the episode, H_t at the end,
  RMS response time sqrt(H_t/M), control effort, wall time per step);
- episodes of the same scenarios and start seeds with ``accident_rate`` > 0 give the phase-2
  columns (response time mean, p95 and worst over all accidents of a scenario group).

Policies: the analytic baselines, the shipped agents, and checkpoints made elsewhere named by
their path (``--policies greedy runs/x/best.zip``), which load only with ``--trust-checkpoints``
because loading one can run code stored in it. A name that is none of these is an error (exit 2)
naming the allowed ones; only the default list skips the shipped agents, with a note, when their
optional ``rl`` extra is missing.

Outputs in ``OUT``: ``results.json`` (one row per cell, with a thinned H_t trace), ``results.csv``
(the same rows without the lists), ``table.md`` (mean ± std per policy and scenario group, ratio to
fixed-time), ``time_cost.png`` (H_t over time per policy on the paper scenario), ``gifs/`` (one
coverage GIF per policy on the paper scenario's first start, reused while unchanged) and
``index.html`` (all of it on one self-contained page, the table sortable); the table is also
printed. Held-out scenarios are ``randomized(seed)`` with seeds from ``HELDOUT_SEED_BASE`` up,
which training must never draw.

The jobs live in their own modules: :mod:`agents.benchmark_cells` (names → cells),
:mod:`agents.benchmark_run` (episodes, workers, the results file), :mod:`agents.benchmark_tables`
(CSV, Markdown, the figure), :mod:`agents.benchmark_gifs` and :mod:`agents.report` (the page);
this module ties them together and holds the command line.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agents.benchmark_cells import (
    ACCIDENT_SUFFIX,
    ANALYTIC_POLICIES,
    DEFAULT_HELDOUT,
    HELDOUT_SEED_BASE,
    OBSTACLE_SCENARIOS,
    REFERENCE_POLICY,
    ROBOT_SCENARIOS,
    ROW_FORMAT,
    Cell,
    build_policy,
    check_policy_names,
    default_policies,
    default_scenarios,
    known_policies,
    make_cells,
    model_fingerprint,
    scenario_by_name,
)
from agents.benchmark_gifs import GIF_SCENARIO, coverage_gifs
from agents.benchmark_run import (
    TRACE_POINTS,
    BenchmarkResult,
    load_rows,
    run_cell,
    run_cells,
    write_atomic,
)
from agents.benchmark_tables import (
    format_table,
    plot_time_cost,
    rows_to_csv,
    summarize_groups,
    summarize_robots,
    table_notes,
)
from agents.report import write_report

__all__ = ["ACCIDENT_SUFFIX", "ANALYTIC_POLICIES", "DEFAULT_ACCIDENT_RATE", "DEFAULT_EPISODES",
           "DEFAULT_HELDOUT", "DEFAULT_OUT", "HELDOUT_SEED_BASE", "REFERENCE_POLICY", "ROW_FORMAT",
           "TRACE_POINTS", "BenchmarkResult", "Cell", "add_arguments", "build_policy",
           "check_policy_names", "default_policies", "default_scenarios", "format_table",
           "known_policies", "load_rows", "make_cells", "model_fingerprint", "plot_time_cost",
           "rows_to_csv", "run", "run_benchmark", "run_cell", "scenario_by_name", "write_atomic"]

DEFAULT_EPISODES = 4
DEFAULT_ACCIDENT_RATE = 0.2
DEFAULT_OUT = "results/benchmark"


def run_benchmark(policies: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int],
                  out: str | Path, *, accident_rate: float = DEFAULT_ACCIDENT_RATE,
                  overrides: dict[str, Any] | None = None, workers: int = 1,
                  progress: bool = True, plot: bool = True, report: bool = True,
                  trust_checkpoints: bool = False) -> BenchmarkResult:
    """Benchmark ``policies`` on ``scenarios`` (see :func:`scenario_by_name`) from each start seed.

    ``overrides`` are scenario fields applied to every scenario (e.g. ``{"horizon": 1.0}``);
    ``accident_rate`` > 0 adds the phase-2 accident episodes. Finished cells already in
    ``out/results.json`` with the same config are reused. A policy name that is unknown, a
    checkpoint path without ``trust_checkpoints``, or a policy that cannot be built raises
    ``ValueError`` before any episode runs; cells that fail are listed in ``failures`` and left
    out of the files. ``report`` writes the coverage GIFs and ``index.html``.
    """
    out = Path(out)
    cells = make_cells(list(dict.fromkeys(policies)), scenarios, seeds,
                       accident_rate=accident_rate, overrides=overrides,
                       trust_checkpoints=trust_checkpoints)
    out.mkdir(parents=True, exist_ok=True)
    result = run_cells(cells, out / "results.json", workers=workers, progress=progress)
    result.files["json"] = out / "results.json"
    result.files["csv"] = out / "results.csv"
    write_atomic(result.files["csv"], rows_to_csv(result.rows))
    result.table = format_table(result.rows, accident_rate=accident_rate, workers=workers)
    result.files["table"] = out / "table.md"
    write_atomic(result.files["table"], result.table)
    if plot and any(r["scenario"] == "paper" for r in result.rows):
        result.files["plot"] = out / "time_cost.png"
        plot_time_cost(result.rows, result.files["plot"])
    if report:
        _write_report(result, cells, out, accident_rate=accident_rate, workers=workers)
    return result


def _write_report(result: BenchmarkResult, cells: Sequence[Cell], out: Path, *,
                  accident_rate: float, workers: int) -> None:
    """Record (or reuse) the coverage GIFs of the finished cells and write ``index.html``."""
    finished = {(r["policy"], r["scenario"], r["seed"]) for r in result.rows}
    gifs, failures = coverage_gifs([c for c in cells if c.key in finished], out / "gifs",
                                   workers=workers)
    result.failures += failures
    on_paper = dict.fromkeys(r["policy"] for r in result.rows if r["scenario"] == GIF_SCENARIO)
    figures = {"Time cost H_t over the episode": result.files["plot"]} if "plot" in result.files \
        else {}
    result.files["report"] = write_report(
        out / "index.html", result.rows,
        [*summarize_groups(result.rows), *filter(None, [summarize_robots(result.rows)])],
        table_notes(result.rows, accident_rate=accident_rate, workers=workers), figures=figures,
        gifs={p: gifs.get(p) for p in on_paper},
        files={"table.md": result.files["table"], "results.csv": result.files["csv"],
               "results.json": result.files["json"]})


# ---- command line ------------------------------------------------------------------------------
def positive_arg(kind: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policies", nargs="+", metavar="NAME",
                        help="policies to run: analytic names, shipped agents, or checkpoint paths "
                        "(default: " + ", ".join(ANALYTIC_POLICIES)
                        + " and every shipped agent; also fixed_time_paper)")
    parser.add_argument("--trust-checkpoints", action="store_true",
                        help="allow --policies to load checkpoint files; loading one can run code "
                        "stored in it, so only pass this for files you trust")
    parser.add_argument("--episodes", type=positive_arg(int), default=DEFAULT_EPISODES,
                        help=f"start seeds 0..E-1 per scenario (default {DEFAULT_EPISODES})")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                        help="explicit start seeds (overrides --episodes)")
    parser.add_argument("--heldout", type=int, default=DEFAULT_HELDOUT, metavar="K",
                        help=f"held-out randomized scenarios (default {DEFAULT_HELDOUT})")
    parser.add_argument("--scenarios", nargs="+", metavar="NAME",
                        help="explicit scenarios: paper, randomized-<seed>[-n<N>], a map "
                        "(warehouse, campus, harbour), obstacles-<seed>[-n<N>], each optionally with real-robot modifiers: +unicycle, +r<radius>, +barrier, "
                        "+range, +sense<R>, +comm<r>, +fail<t> (e.g. paper+r1+barrier); "
                        "--robots adds the robots group (overrides --heldout)")
    parser.add_argument("--robots", action="store_true",
                        help="also run the real-robot scenarios: " + ", ".join(ROBOT_SCENARIOS))
    parser.add_argument("--obstacles", action="store_true",
                        help="also run the obstacle worlds (the maps and held-out randomized "
                             "obstacle worlds): " + ", ".join(OBSTACLE_SCENARIOS))
    parser.add_argument("--accident-rate", type=float, default=DEFAULT_ACCIDENT_RATE, metavar="R",
                        help="accidents per second in the response-time episodes; 0 skips them "
                        f"(default {DEFAULT_ACCIDENT_RATE})")
    parser.add_argument("--horizon", type=positive_arg(float), metavar="S",
                        help="override every scenario's episode length, s (quick runs)")
    parser.add_argument("--workers", type=positive_arg(int), default=min(2, os.cpu_count() or 1),
                        help="episodes run in parallel processes (default: min(2, cores))")
    parser.add_argument("--out", default=DEFAULT_OUT,
                        help=f"output folder; finished cells there are reused (default {DEFAULT_OUT})")
    parser.add_argument("--no-plot", action="store_true", help="skip time_cost.png")
    parser.add_argument("--no-report", action="store_true",
                        help="skip the coverage GIFs and index.html")


def run(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    try:
        result = run_benchmark(
            args.policies or default_policies(),
            [*(args.scenarios or default_scenarios(args.heldout)),
             *(ROBOT_SCENARIOS if args.robots else []),
             *(OBSTACLE_SCENARIOS if args.obstacles else [])],
            args.seeds if args.seeds else list(range(args.episodes)), args.out,
            accident_rate=args.accident_rate,
            overrides={"horizon": args.horizon} if args.horizon else None,
            workers=args.workers, plot=not args.no_plot, report=not args.no_report,
            trust_checkpoints=args.trust_checkpoints)
    except ValueError as exc:
        print(f"tocc benchmark: error: {exc}", file=sys.stderr)
        return 2
    print(result.table)
    print(f"{result.computed} episode(s) run, {result.reused} reused, {len(result.failures)} "
          f"failed in {time.perf_counter() - start:.0f} s; files: "
          + ", ".join(str(p) for p in result.files.values()))
    return 1 if result.failures else 0

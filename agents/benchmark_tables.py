"""The benchmark's tables and figure: ``results.csv``, ``table.md`` and ``time_cost.png``.

:func:`summarize_groups` computes the summary once (mean ± std per policy and scenario group, the
ratio to fixed-time paired by scenario and seed, pooled response times); :func:`format_table`
writes it as Markdown and :mod:`agents.report` as a sortable HTML table. Runs with real-robot
scenarios (group ``"robots"``) get one more table, :func:`summarize_robots`: each variant against
its base scenario (collisions, separation, the safety filter, failures and recovery).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark_cells import (
    ACCIDENT_SUFFIX,
    GAP_FROM,
    GAP_TO,
    HELDOUT_SEED_BASE,
    REFERENCE_POLICY,
    ROBOT_GROUP,
    robot_modifiers,
)
from agents.benchmark_obstacles import format_obstacle_table
from agents.benchmark_run import write_atomic
from tocc_env.incidents import Accident, summarize

SUMMARY_KEYS = ("mean_time_cost", "final_time_cost", "rms_response_time", "control_effort",
                "ms_per_step")
COLUMNS = ("policy", "period s", "n", "H̄_t", "H_t end", "RMS resp. s", "effort m/s", "step ms",
           f"H̄_t / {REFERENCE_POLICY}", f"{GAP_FROM} → {GAP_TO} gap closed", "resp. mean s",
           "resp. p95 s", "resp. worst s")


@dataclass(frozen=True)
class SummaryLine:
    """One policy's line of a group's table: ``texts`` as printed, one per :data:`COLUMNS`
    entry, and ``values`` the number each text stands for (None for "—"), to sort by."""

    policy: str
    texts: tuple[str, ...]
    values: tuple[float | str | None, ...]


@dataclass(frozen=True)
class GroupSummary:
    """A scenario group's table: how many scenarios and start seeds, one line per policy."""

    group: str
    n_scenarios: int
    n_seeds: int
    lines: tuple[SummaryLine, ...]
    gap: float | None = None   # 1 − ΣH̄_t(planner) / ΣH̄_t(greedy) over the episodes both ran

    @property
    def title(self) -> str:
        title = f"{self.group}: {self.n_scenarios} scenario(s) × {self.n_seeds} start seed(s)"
        if self.gap is not None:
            title += f"; {GAP_FROM} → {GAP_TO} gap {100 * self.gap:.1f} %"
        return title


def rows_to_csv(rows: list[dict[str, Any]]) -> str:
    """The rows as CSV, without the per-episode lists (traces, response times); the columns are
    every row's keys in order of first appearance (real-robot rows add theirs; others leave them
    empty)."""
    columns = [k for k in dict.fromkeys(k for r in rows for k in r)
               if not any(isinstance(r.get(k), list) for r in rows)]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _mean_std(values: Sequence[float], digits: int) -> tuple[str, float | None]:
    if not values:
        return "—", None
    arr = np.asarray(values, dtype=float)
    spread = arr.std(ddof=1) if len(arr) > 1 else 0.0
    return f"{arr.mean():.{digits}f} ± {spread:.{digits}f}", float(arr.mean())


def _digits(values: Sequence[float]) -> int:
    """Decimals that show about three significant figures of the typical value."""
    typical = float(np.median(np.abs(values))) if len(values) else 0.0
    return max(0, 2 - math.floor(math.log10(typical))) if typical > 0 else 2


def _split(rows: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(accident-free rows, accident rows)."""
    return ([r for r in rows if not r["scenario"].endswith(ACCIDENT_SUFFIX)],
            [r for r in rows if r["scenario"].endswith(ACCIDENT_SUFFIX)])


def _gap(g1: list[dict[str, Any]]) -> tuple[dict[tuple[str, int], tuple[float, float]], float | None]:
    """Per (scenario, seed) both ends of the greedy → planner gap, and the gap over all of them."""
    ends: dict[str, dict[tuple[str, int], float]] = {GAP_FROM: {}, GAP_TO: {}}
    for r in g1:
        if r["policy"] in ends:
            ends[r["policy"]][(r["scenario"], r["seed"])] = r["mean_time_cost"]
    both = {k: (ends[GAP_FROM][k], ends[GAP_TO][k]) for k in ends[GAP_FROM] if k in ends[GAP_TO]}
    if not both:
        return both, None
    start, end = (sum(v) for v in zip(*both.values(), strict=True))
    return both, 1.0 - end / start


def _gap_closed(mine: list[dict[str, Any]], both: dict[tuple[str, int], tuple[float, float]]
                ) -> tuple[str, float | None]:
    """(ΣH̄ greedy − ΣH̄ policy) / (ΣH̄ greedy − ΣH̄ planner) over the episodes all three ran:
    0 is greedy, 1 the planner; summed, so one lucky start does not dominate."""
    keys = [(r["scenario"], r["seed"]) for r in mine if (r["scenario"], r["seed"]) in both]
    greedy = sum(both[k][0] for k in keys)
    width = greedy - sum(both[k][1] for k in keys)
    if not keys or width <= 0:
        return "—", None
    mean = {(r["scenario"], r["seed"]): r["mean_time_cost"] for r in mine}
    closed = (greedy - sum(mean[k] for k in keys)) / width
    return f"{closed:.2f}", float(closed)


def _policy_line(policy: str, mine: list[dict[str, Any]], accidents: list[dict[str, Any]],
                 g1: list[dict[str, Any]], reference: dict[tuple[str, int], float],
                 both: dict[tuple[str, int], tuple[float, float]]) -> SummaryLine:
    stats = [_mean_std([r[k] for r in mine], _digits([r[k] for r in g1])) for k in SUMMARY_KEYS]
    ratios = [r["mean_time_cost"] / reference[(r["scenario"], r["seed"])] for r in mine
              if (r["scenario"], r["seed"]) in reference]
    pooled = summarize(Accident(**{**a, "position": tuple(a["position"])})
                       for r in accidents for a in r["accident_log"])
    response = [(f"{pooled[k]:.2f}", float(pooled[k])) if pooled["resolved"] else ("—", None)
                for k in ("mean", "p95", "worst")]
    periods = sorted({r["control_period"] for r in mine + accidents})
    label = policy + (" (unsaturated)" if any(not r["saturate"] for r in mine) else "")
    label += " (privileged)" if any(r.get("privileged") for r in mine + accidents) else ""
    cells = [(label, label), ("/".join(f"{p:g}" for p in periods), periods[0] if periods else None),
             (str(len(mine)), float(len(mine))), *stats, _mean_std(ratios, 3),
             _gap_closed(mine, both), *response]
    return SummaryLine(policy, tuple(t for t, _ in cells), tuple(v for _, v in cells))


def summarize_groups(rows: list[dict[str, Any]]) -> list[GroupSummary]:
    """One summary per scenario group (in order of first appearance), one line per policy."""
    phase1, phase2 = _split(rows)
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    summaries = []
    for group in dict.fromkeys(r["group"] for r in rows):
        g1 = [r for r in phase1 if r["group"] == group]
        g2 = [r for r in phase2 if r["group"] == group]
        reference = {(r["scenario"], r["seed"]): r["mean_time_cost"] for r in g1
                     if r["policy"] == REFERENCE_POLICY}
        both, gap = _gap(g1)
        lines = []
        for policy in policies:
            mine = [r for r in g1 if r["policy"] == policy]
            accidents = [r for r in g2 if r["policy"] == policy]
            if mine or accidents:
                lines.append(_policy_line(policy, mine, accidents, g1, reference, both))
        summaries.append(GroupSummary(group, len({r["scenario"] for r in g1}),
                                      len({r["seed"] for r in g1 + g2}), tuple(lines), gap))
    return summaries


# ---- real robots -------------------------------------------------------------------------------
ROBOT_COLUMNS = ("policy", "scenario", "n", "ΣH̄_t", "H̄_t", "÷ base", "÷ no barrier",
                 "collision steps",
                 "min sep. m", "unsolved filter steps", "filtered steps", "failure jump",
                 "recovery s")


@dataclass(frozen=True)
class RobotSummary:
    """The real-robot table: one line per (policy, scenario) of the ``robots`` group, texts and
    values as in :class:`SummaryLine` (one per :data:`ROBOT_COLUMNS` entry); ``missing`` lists
    the (policy, scenario) pairs of the run with no row there (refused or failed)."""

    lines: tuple[SummaryLine, ...]
    missing: tuple[tuple[str, str], ...] = ()


def _total(values: list[Any], digits: int = 0) -> tuple[str, float | None]:
    if not values or any(v is None for v in values):
        return "—", None
    total = float(sum(values))
    return f"{total:.{digits}f}", total


def _paired_ratio(policy: str, other: str | None, mine: list[dict[str, Any]],
                  means: dict[tuple[str, str, int], float]) -> tuple[str, float | None]:
    """ΣH̄_t of ``mine`` ÷ ΣH̄_t of the same policy on scenario ``other``, over the seeds both ran."""
    paired = [r for r in mine if (policy, other, r["seed"]) in means]
    if other is None or not paired:
        return "—", None
    ratio = (sum(r["mean_time_cost"] for r in paired)
             / sum(means[(policy, other, r["seed"])] for r in paired))
    return f"{ratio:.3f}", ratio


def _without_barrier(name: str) -> str | None:
    """The name of the same scenario without its ``barrier`` modifier (None if it has none)."""
    base, mods = robot_modifiers(name)
    if "barrier" not in mods:
        return None
    return "+".join([base, *(m for m in mods if m != "barrier")])


def _robot_line(policy: str, name: str, mine: list[dict[str, Any]],
                means_of: dict[tuple[str, str, int], float]) -> SummaryLine:
    means = [r["mean_time_cost"] for r in mine]
    digits = _digits(means)
    ratio_cell = _paired_ratio(policy, robot_modifiers(name)[0], mine, means_of)
    filter_cell = _paired_ratio(policy, _without_barrier(name), mine, means_of)
    seps = [r["min_separation"] for r in mine if r.get("min_separation") is not None]
    jumps = [r["failure_jump"] for r in mine if r.get("failure_jump") is not None]
    failed = [r for r in mine if r.get("failure_time") is not None and r.get("failure_jump")
              is not None]
    recovered = [r["recovery_time"] for r in failed if r.get("recovery_time") is not None]
    if failed:
        mean = float(np.mean(recovered)) if recovered else None
        recovery = (f"{mean:.2f} ({len(recovered)}/{len(failed)})" if recovered
                    else f"never (0/{len(failed)})", mean)
    else:
        recovery = ("—", None)
    cells = [(policy, policy), (name, name), (str(len(mine)), float(len(mine))),
             (f"{sum(means):.{digits}f}", float(sum(means))), _mean_std(means, digits), ratio_cell,
             filter_cell,
             _total([r.get("collision_steps") for r in mine]),
             (f"{min(seps):.2f}", float(min(seps))) if seps else ("—", None),
             _total([r.get("unsolved_filter_steps") for r in mine]),
             _total([r.get("filtered_steps") for r in mine]),
             (f"{100 * np.mean(jumps):+.1f} %", float(np.mean(jumps))) if jumps else ("—", None),
             recovery]
    return SummaryLine(policy, tuple(t for t, _ in cells), tuple(v for _, v in cells))


def summarize_robots(rows: list[dict[str, Any]]) -> RobotSummary | None:
    """The real-robot table over the accident-free rows of the ``robots`` group (None without
    any): per (policy, scenario) ΣH̄_t and mean ± std over seeds, ΣH̄_t ÷ the same policy's ΣH̄_t
    on the base scenario (the name before the first ``+``) over the seeds both ran, the same ÷
    the scenario without its ``barrier`` modifier (what the safety filter costs), collision
    steps summed, the least separation, filter steps summed, the mean jump of H_t at the first
    failure and the mean recovery time (over the episodes that recovered, with how many did)."""
    phase1, _ = _split(rows)
    mine = [r for r in phase1 if r["group"] == ROBOT_GROUP]
    if not mine:
        return None
    means_of = {(r["policy"], r["scenario"], r["seed"]): r["mean_time_cost"] for r in phase1}
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    scenarios = list(dict.fromkeys(r["scenario"] for r in mine))
    lines, missing = [], []
    for policy in policies:
        for name in scenarios:
            these = [r for r in mine if r["policy"] == policy and r["scenario"] == name]
            if these:
                lines.append(_robot_line(policy, name, these, means_of))
            else:
                missing.append((policy, name))
    return RobotSummary(tuple(lines), tuple(missing))


def robot_notes(summary: RobotSummary) -> list[str]:
    """What the real-robot table's columns mean (and which pairs have no row)."""
    notes = [
        ("real robots: ÷ base is ΣH̄_t on the variant ÷ ΣH̄_t of the same policy on its base "
         "scenario (the name before the first '+': paper+r1+barrier ÷ paper) over the start "
         "seeds both ran (robots with a radius start ≥ 2r apart, so where a start of the base "
         "has a closer pair the variant starts elsewhere); ÷ no barrier: the same against the "
         "scenario without '+barrier' (paper+r1+barrier ÷ paper+r1: same starts, so this is what "
         "the safety filter costs); collision steps: steps after which some pair of robots was "
         "closer than 2·radius, summed over episodes; min sep.: the least clearance "
         "‖p_i − p_j‖ − 2r after a "
         "step (negative: overlap); unsolved / filtered filter steps: steps in which the barrier "
         "filter's QP failed / changed a command, summed; failure jump: H_t just after ÷ just "
         "before the first failure − 1, mean; recovery s: mean time from the failure until H_t is "
         "within 5 % of the local optimum of its basin (the generalized Lloyd map from the "
         "survivors' positions, density frozen, sampled every 0.25 s; agents/recovery.py), "
         "over the episodes that recovered (recovered/failed).")]
    if summary.missing:
        notes.append("no rows on a real-robot scenario (the policy refuses it, or its cells "
                     "failed): " + ", ".join(f"{p} on {s}" for p, s in summary.missing) + ".")
    return notes


def format_robot_table(summary: RobotSummary) -> list[str]:
    """The real-robot table as Markdown lines (a section of :func:`format_table`)."""
    lines = [f"## {ROBOT_GROUP}: real-robot variants against their base scenario", "",
             "| " + " | ".join(ROBOT_COLUMNS) + " |",
             "|---|---" + "|---:" * (len(ROBOT_COLUMNS) - 2) + "|"]
    lines += ["| " + " | ".join(line.texts) + " |" for line in summary.lines]
    lines.append("")
    return lines


def table_notes(rows: list[dict[str, Any]], *, accident_rate: float, workers: int = 1) -> list[str]:
    """The notes under the table: what each column means and which policies reached no accident."""
    _, phase2 = _split(rows)
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    notes = [
        ("H̄_t: the time cost H_t averaged over the episode's steps; H_t end: at the horizon; "
         "RMS resp.: sqrt(mean H_t / mean M), the RMS time to reach an accident drawn from ψ; "
         "effort: mean ‖u_i‖ over steps and robots; step ms: wall time per env step, policy + env "
         f"({workers} worker process(es) on this machine); period: how often the policy acts. "
         "Mean ± std over episodes."),
        (f"H̄_t / {REFERENCE_POLICY}: the ratio paired by scenario and start seed (< 1 is "
         "better); held-out scenarios differ in team size and risk, so compare them through it."),
        (f"{GAP_FROM} → {GAP_TO} gap closed: (ΣH̄_t {GAP_FROM} − ΣH̄_t policy) / (ΣH̄_t "
         f"{GAP_FROM} − ΣH̄_t {GAP_TO}) over the episodes they all ran: 0 is {GAP_FROM}, 1 the "
         f"{GAP_TO}; the gap in each heading is 1 − ΣH̄_t {GAP_TO} / ΣH̄_t {GAP_FROM}, the room "
         "a better choice of basin leaves (DESIGN.md, 'Where the room to learn is')."),
        ("(privileged): the policy reads more than the robots' observations (the planner: the "
         "whole density field and its known future); the others act from the observations alone."),
        (f"held-out: randomized(seed) for seeds from {HELDOUT_SEED_BASE} up (2–16 robots), "
         "worlds that training does not draw."),
    ]
    if phase2:
        notes.append(
            "resp.: response times over all accidents of the group, from separate episodes with "
            f"accident_rate = {accident_rate:g}/s (same scenarios and start seeds), because "
            "accidents perturb H_t; accidents not reached by the horizon are left out.")
        missing = sorted({p for p in policies
                          if not any(r["accidents_reached"] for r in phase2 if r["policy"] == p)})
        if missing:
            notes.append(f"no accident was reached in the accident episodes of: {', '.join(missing)}.")
    robots = summarize_robots(rows)
    if robots is not None:
        notes += robot_notes(robots)
    return notes


def format_table(rows: list[dict[str, Any]], *, accident_rate: float, workers: int = 1) -> str:
    """The Markdown table: one section per scenario group, one line per policy."""
    lines = ["# tocc benchmark", ""]
    for summary in summarize_groups(rows):
        lines += [f"## {summary.title}", "", "| " + " | ".join(COLUMNS) + " |",
                  "|---" + "|---:" * (len(COLUMNS) - 1) + "|"]
        lines += ["| " + " | ".join(line.texts) + " |" for line in summary.lines]
        lines.append("")
    robots = summarize_robots(rows)
    if robots is not None:
        lines += format_robot_table(robots)
    lines += format_obstacle_table(rows)
    lines.append("Notes:")
    lines += [f"- {note}" for note in table_notes(rows, accident_rate=accident_rate,
                                                    workers=workers)]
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
    reference = means.get(REFERENCE_POLICY)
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

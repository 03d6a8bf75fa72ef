"""The obstacle-worlds table of ``tocc benchmark``: each policy on each map and obstacle world.

One line per (policy, scenario) of the group ``"obstacles"`` (the maps ``warehouse``,
``campus``, ``harbour`` and ``obstacles-<seed>`` worlds): ΣH̄_t over the start seeds, ÷ the same
starts standing still and ÷ Lloyd (paired by seed), and the steps after which a robot stood
outside free space, summed over every episode of the scenario, accident episodes included.
"""

from __future__ import annotations

from typing import Any

from agents.benchmark_cells import ACCIDENT_SUFFIX, OBSTACLE_GROUP

OBSTACLE_COLUMNS = ("policy", "scenario", "n", "ΣH̄_t", "÷ still", "÷ lloyd", "blocked steps")


def _ratio(mine: list[dict[str, Any]], other: dict[int, float]) -> str:
    paired = [r for r in mine if r["seed"] in other]
    if not paired:
        return "—"
    return f"{sum(r['mean_time_cost'] for r in paired) / sum(other[r['seed']] for r in paired):.3f}"


def obstacle_lines(rows: list[dict[str, Any]]) -> list[tuple[str, ...]]:
    """The table's lines (texts per :data:`OBSTACLE_COLUMNS`); empty without obstacle rows."""
    group = [r for r in rows if r["group"] == OBSTACLE_GROUP]
    phase1 = [r for r in group if not r["scenario"].endswith(ACCIDENT_SUFFIX)]
    lines = []
    means = {(r["policy"], r["scenario"]): {} for r in phase1}
    for r in phase1:
        means[(r["policy"], r["scenario"])][r["seed"]] = r["mean_time_cost"]
    for name in dict.fromkeys(r["scenario"] for r in phase1):
        still, lloyd = means.get(("still", name), {}), means.get(("lloyd", name), {})
        for policy in dict.fromkeys(r["policy"] for r in rows):
            mine = [r for r in phase1 if r["policy"] == policy and r["scenario"] == name]
            if not mine:
                continue
            every = [r for r in group if r["policy"] == policy
                     and r["scenario"] in (name, name + ACCIDENT_SUFFIX)]
            total = sum(r["mean_time_cost"] for r in mine)
            lines.append((policy, name, str(len(mine)), f"{total:.0f}", _ratio(mine, still),
                          _ratio(mine, lloyd), str(sum(r.get("blocked_steps", 0) for r in every))))
    return lines


def format_obstacle_table(rows: list[dict[str, Any]]) -> list[str]:
    """The table as Markdown lines with its note (no lines without obstacle rows)."""
    lines = obstacle_lines(rows)
    if not lines:
        return []
    note = ("Arrival times are free-space shortest paths over the speed; ÷ still and ÷ lloyd: "
            "ΣH̄_t ÷ the same start seeds' ΣH̄_t standing still / under Lloyd; blocked steps: "
            "steps after which a robot stood outside free space, over every episode of the "
            "scenario (accident episodes included, disturbance on).")
    return [f"## {OBSTACLE_GROUP}: each policy on each world with obstacles", "",
            "| " + " | ".join(OBSTACLE_COLUMNS) + " |",
            "|---|---" + "|---:" * (len(OBSTACLE_COLUMNS) - 2) + "|",
            *("| " + " | ".join(line) + " |" for line in lines), "", note, ""]

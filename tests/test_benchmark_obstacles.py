"""The obstacle group of ``tocc benchmark``: names, rows with blocked steps, and its table."""

from __future__ import annotations

import json

import pytest

from agents import benchmark
from agents.benchmark_cells import OBSTACLE_GROUP, OBSTACLE_SCENARIOS, scenario_by_name
from agents.benchmark_obstacles import obstacle_lines
from agents.cli import main
from tocc_env.scenarios import get, randomized, randomized_obstacles


def test_maps_and_obstacle_worlds_are_benchmark_scenarios():
    for name in ("warehouse", "campus", "harbour"):
        group, sc = scenario_by_name(name)
        assert group == OBSTACLE_GROUP and sc == get(name)
    group, sc = scenario_by_name("obstacles-10004-n8")
    assert group == OBSTACLE_GROUP and sc == randomized_obstacles(10004, n_robots=8)
    assert sc.speeds == randomized(10004, n_robots=8).speeds and sc.obstacles
    group, sc = scenario_by_name("campus+r1+barrier")
    assert group == "robots" and sc.geodesic and sc.safety == "barrier"
    assert all(scenario_by_name(name)[0] == OBSTACLE_GROUP for name in OBSTACLE_SCENARIOS)
    with pytest.raises(ValueError, match="'warehouse'"):
        scenario_by_name("warehose")


def _row(policy, scenario, seed, h, blocked=0):
    return {"policy": policy, "scenario": scenario, "group": OBSTACLE_GROUP, "seed": seed,
            "mean_time_cost": h, "blocked_steps": blocked}


def test_the_table_pairs_starts_and_sums_blocked_steps_over_accident_episodes():
    rows = [_row("still", "campus", 1, 100.0), _row("still", "campus", 2, 300.0),
            _row("lloyd", "campus", 1, 50.0), _row("lloyd", "campus", 2, 150.0),
            _row("greedy", "campus", 1, 40.0, blocked=2),
            _row("greedy", "campus+accidents", 1, 45.0, blocked=3)]
    lines = {line[0]: line for line in obstacle_lines(rows)}
    assert set(lines) == {"still", "lloyd", "greedy"}
    assert lines["lloyd"][3:] == ("200", "0.500", "1.000", "0")
    # greedy ran seed 1 only: paired with seed 1 of still (100) and lloyd (50).
    assert lines["greedy"][2:] == ("1", "40", "0.400", "0.800", "5")


def test_a_tiny_obstacle_run_writes_rows_with_blocked_steps_and_the_table(tmp_path):
    out = tmp_path / "bench"
    assert main(["benchmark", "--policies", "still", "greedy", "planner", "--scenarios",
                 "harbour", "--seeds", "1", "--horizon", "0.5", "--accident-rate", "0.5",
                 "--workers", "1", "--out", str(out), "--no-report", "--no-plot"]) == 0
    rows = json.loads((out / "results.json").read_text())
    assert {r["policy"] for r in rows} == {"still", "greedy", "planner"}
    assert all(r["blocked_steps"] == 0 and r["group"] == OBSTACLE_GROUP for r in rows)
    table = (out / "table.md").read_text()
    assert "## obstacles: each policy on each world with obstacles" in table
    assert "| planner | harbour |" in table


def test_the_obstacles_flag_adds_the_group(monkeypatch):
    seen = {}

    def fake_run(policies, scenarios, *args, **kwargs):
        seen["scenarios"] = scenarios
        raise SystemExit(0)

    monkeypatch.setattr(benchmark, "run_benchmark", fake_run)
    with pytest.raises(SystemExit):
        main(["benchmark", "--policies", "still", "--obstacles", "--heldout", "0"])
    assert seen["scenarios"][-len(OBSTACLE_SCENARIOS):] == list(OBSTACLE_SCENARIOS)

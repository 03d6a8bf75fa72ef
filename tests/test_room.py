"""``tocc room``: the Lloyd optima it compares with, its rows' properties, and the command."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import room
from agents.cli import main
from tocc_env.scenarios import randomized


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), x=st.floats(1.0, 99.0), y=st.floats(1.0, 99.0))
def test_one_robot_ends_on_the_density_centroid_with_the_quadrature_cost(seed: int, x: float,
                                                                        y: float) -> None:
    # One robot's cell is the whole square: its optimum is the centroid of the density, and its
    # H_t the second moment there, both summed here directly over the grid's cell midpoints.
    sc = randomized(seed, n_robots=1)
    t = 7.0
    grid = sc.risk.grid(t)
    h = sc.side / sc.resolution
    axis = (np.arange(sc.resolution) + 0.5) * h
    qx, qy = np.meshgrid(axis, axis, indexing="xy")
    mass = grid.sum()
    centroid = np.array([(qx * grid).sum(), (qy * grid).sum()]) / mass
    expected = ((qx - centroid[0]) ** 2 + (qy - centroid[1]) ** 2) * grid
    expected = expected.sum() * h * h / sc.speeds_array[0] ** 2
    end, cost = room.lloyd_optima(sc, np.array([[[x, y]]]), t, iterations=2)
    np.testing.assert_allclose(end[0, 0], centroid, atol=1e-9)
    assert cost[0] == pytest.approx(expected, rel=1e-9)


OPTS = {"policy": "greedy", "every": 20.0, "restarts": 3, "iterations": 10, "restart_seed": 0}


@pytest.fixture(scope="module")
def row() -> dict:
    return room.room_row(("randomized-3-n6", 1000, OPTS))


def test_basin_is_never_above_the_policy_and_best_never_above_the_basin(row: dict) -> None:
    # The Lloyd map only lowers H_t on the grid (centroids, then the cells re-drawn), and best
    # takes the minimum over the basin and the restarts.
    own = np.array(row["policy_time_cost"])
    basin = np.array(row["basin_time_cost"])
    best = np.array(row["best_time_cost"])
    assert np.all(basin <= own * (1 + 1e-9))
    assert np.all(best <= basin)
    np.testing.assert_allclose(row["time"], [0.0, 20.0, 40.0, 60.0])
    assert (row["scenario"], row["seed"], row["n_robots"]) == ("randomized-3-n6", 1000, 6)
    assert row["mean_time_cost"] > 0


def test_a_row_is_the_same_whatever_ran_before_it(row: dict) -> None:
    room.room_row(("paper", 1000, {**OPTS, "every": 30.0}))
    assert room.room_row(("randomized-3-n6", 1000, OPTS)) == row


def test_the_table_sums_starts_and_splits_the_episode(row: dict) -> None:
    other = {**row, "seed": 1001}
    table = room.room_table([row, other], settled=10.0)
    lines = table.splitlines()
    assert len(lines) == 4   # head, rule, one scenario, all
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[:3] == ["randomized-3-n6", "6", "2"]
    assert float(cells[3]) == pytest.approx(2 * row["mean_time_cost"], abs=0.5)
    own, best = np.array(row["policy_time_cost"]), np.array(row["best_time_cost"])
    assert float(cells[5].strip("*")) == pytest.approx(best.sum() / own.sum(), abs=5e-4)
    late = np.array(row["time"]) >= 10.0
    assert float(cells[7]) == pytest.approx(best[late].sum() / own[late].sum(), abs=5e-4)


def _args(tmp_path, *extra: str) -> list[str]:
    return ["room", "--scenarios", "randomized-3-n6", "--seeds", "1000", "--every", "30",
            "--restarts", "2", "--iterations", "5", "--workers", "1", "--no-progress",
            "--out", str(tmp_path), *extra]


def test_the_command_writes_its_files_and_reuses_its_rows(tmp_path, capsys) -> None:
    assert main(_args(tmp_path)) == 0
    first = json.loads((tmp_path / "results.json").read_text())
    assert (tmp_path / "room.png").stat().st_size > 0
    assert "randomized-3-n6" in (tmp_path / "table.md").read_text()
    capsys.readouterr()
    assert main(_args(tmp_path)) == 0
    assert "0 episode(s) measured, 1 reused" in capsys.readouterr().out
    assert json.loads((tmp_path / "results.json").read_text()) == first
    # Other arguments: the row is measured again, and the saved one stays beside it.
    assert main(_args(tmp_path, "--restarts", "3")) == 0
    assert "1 episode(s) measured, 0 reused" in capsys.readouterr().out
    rows = json.loads((tmp_path / "results.json").read_text())
    assert [r["restarts"] for r in rows] == [2, 3] and rows[0] == first[0]
    # Another start: the rows already saved are kept, and the first one is still reused.
    assert main(_args(tmp_path, "--seeds", "1000", "1001")) == 0
    assert "1 episode(s) measured, 1 reused" in capsys.readouterr().out
    rows = json.loads((tmp_path / "results.json").read_text())
    assert sorted((r["seed"], r["restarts"]) for r in rows) == [(1000, 2), (1000, 3), (1001, 2)]


@pytest.mark.parametrize(("extra", "message"), [
    (["--policy", "gredy"], "gredy"),
    (["--scenarios", "warehouse"], "convex scenarios only"),
    (["--scenarios", "paper+fail5"], "failures"),
    (["--restarts", "-1"], "--restarts"),
    (["--seeds", "1", "1"], "distinct"),
])
def test_bad_arguments_are_refused_by_name(tmp_path, capsys, extra: list[str],
                                           message: str) -> None:
    assert main(_args(tmp_path, *extra)) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()


def test_nonpositive_every_is_refused_by_the_parser() -> None:
    p = argparse.ArgumentParser()
    room.add_arguments(p)
    with pytest.raises(SystemExit):
        p.parse_args(["--every", "0"])

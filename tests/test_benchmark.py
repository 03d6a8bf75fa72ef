"""``tocc benchmark`` on a tiny grid of cells: files, row keys, reuse of finished cells, atomicity."""

from __future__ import annotations

import csv
import json

import pytest

from agents import benchmark
from agents.cli import main

SHORT = ["--horizon", "0.5"]   # 50 env steps per episode
TINY = ["--policies", "still", "random", "--scenarios", "paper", "--seeds", "0", "1",
        "--accident-rate", "0", "--workers", "1", *SHORT]
KEYS = {"policy", "scenario", "seed", "mean_time_cost", "final_time_cost", "rms_response_time",
        "control_effort", "ms_per_step", "control_period", "config"}


def _rows(out):
    return json.loads((out / "results.json").read_text())


def _count_cells(monkeypatch) -> list:
    """Record every cell the benchmark runs (still running it)."""
    ran = []
    real = benchmark.run_cell

    def counting(cell):
        ran.append(cell.key)
        return real(cell)

    monkeypatch.setattr(benchmark, "run_cell", counting)
    return ran


def test_tiny_benchmark_writes_every_file(tmp_path, capsys):
    assert main(["benchmark", *TINY, "--out", str(tmp_path)]) == 0
    rows = _rows(tmp_path)
    assert len(rows) == 4
    assert {(r["policy"], r["seed"]) for r in rows} == {(p, s) for p in ("still", "random")
                                                        for s in (0, 1)}
    for row in rows:
        assert KEYS <= row.keys() and row["scenario"] == "paper"
        assert row["mean_time_cost"] > 0 and row["rms_response_time"] > 0
    assert rows[0]["control_effort"] == 0.0   # "still" comes first and never moves
    with open(tmp_path / "results.csv", newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 4
    assert (tmp_path / "time_cost.png").stat().st_size > 1000
    table = (tmp_path / "table.md").read_text()
    assert "| still |" in table and "| random |" in table
    assert table in capsys.readouterr().out


def test_rerun_skips_finished_cells_and_redoes_stale_ones(tmp_path, monkeypatch):
    out = ["--out", str(tmp_path)]
    assert main(["benchmark", *TINY, *out]) == 0
    first = _rows(tmp_path)
    ran = _count_cells(monkeypatch)
    assert main(["benchmark", *TINY, *out]) == 0
    assert ran == [] and _rows(tmp_path) == first
    # Another horizon is another config: the rows are recomputed and replace the stale ones.
    assert main(["benchmark", *TINY, *out, "--horizon", "0.3"]) == 0
    assert len(ran) == 4
    rows = _rows(tmp_path)
    assert len(rows) == 4 and {r["horizon"] for r in rows} == {0.3}
    # A run over a subset keeps the other rows of the file.
    assert main(["benchmark", *TINY, *out, "--policies", "still"]) == 0
    assert len(_rows(tmp_path)) == 4


def test_interrupted_run_keeps_finished_cells(tmp_path, monkeypatch):
    real = benchmark.run_cell
    calls = []

    def interrupted(cell):
        calls.append(cell.key)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(cell)

    monkeypatch.setattr(benchmark, "run_cell", interrupted)
    with pytest.raises(KeyboardInterrupt):
        main(["benchmark", *TINY, "--out", str(tmp_path)])
    assert len(_rows(tmp_path)) == 2               # a valid file with the two finished cells
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]   # no temp file left
    monkeypatch.undo()
    ran = _count_cells(monkeypatch)
    assert main(["benchmark", *TINY, "--out", str(tmp_path)]) == 0
    assert ran == [calls[2], ("random", "paper", 1)] and len(_rows(tmp_path)) == 4


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "results.json"
    benchmark.write_atomic(target, "[]")

    def broken(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(benchmark.os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        benchmark.write_atomic(target, "[" + "1," * 10_000 + "1]")
    assert target.read_text() == "[]" and [p.name for p in tmp_path.iterdir()] == ["results.json"]


def test_missing_policy_is_skipped_and_failures_are_reported(tmp_path, monkeypatch, capsys):
    result = benchmark.run_benchmark(["still", "no_such_policy"], ["paper"], [0], tmp_path,
                                     accident_rate=0, overrides={"horizon": 0.5}, progress=False)
    assert "skipping policy 'no_such_policy'" in capsys.readouterr().err
    assert [r["policy"] for r in result.rows] == ["still"] and not result.failures

    def failing(cell):
        raise RuntimeError("boom")

    monkeypatch.setattr(benchmark, "run_cell", failing)
    args = ["benchmark", "--policies", "random", "--scenarios", "paper", "--seeds", "0",
            "--accident-rate", "0", "--workers", "1", *SHORT, "--out", str(tmp_path)]
    assert main(args) == 1
    assert "RuntimeError: boom" in capsys.readouterr().err
    assert [r["policy"] for r in _rows(tmp_path)] == ["still"]


def test_accident_episodes_are_separate_rows(tmp_path):
    result = benchmark.run_benchmark(["still"], ["paper", "randomized-10000"], [0], tmp_path,
                                     accident_rate=0.5, overrides={"horizon": 0.5},
                                     progress=False, plot=False)
    by_name = {r["scenario"]: r for r in result.rows}
    assert set(by_name) == {"paper", "paper+accidents", "randomized-10000",
                            "randomized-10000+accidents"}
    assert by_name["paper"]["accident_rate"] == 0 and by_name["paper+accidents"]["accident_rate"] == 0.5
    assert by_name["randomized-10000"]["group"] == "held-out"
    for row in result.rows:
        assert {"response_time_mean", "response_time_p95", "response_time_max"} <= row.keys()
    assert "## held-out" in result.table and "resp. p95 s" in result.table


def test_bad_arguments_fail_clearly(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown benchmark scenario"):
        benchmark.scenario_by_name("papper")
    with pytest.raises(ValueError, match="distinct"):
        benchmark.make_cells(["still"], ["paper"], [1, 1])
    (tmp_path / "results.json").write_text("{not json")
    assert main(["benchmark", *TINY, "--out", str(tmp_path)]) == 2
    assert "not a benchmark results file" in capsys.readouterr().err


@pytest.mark.slow
def test_worker_processes_give_the_same_rows(tmp_path):
    serial = benchmark.run_benchmark(["still", "random"], ["paper"], [0, 1], tmp_path / "a",
                                     accident_rate=0, overrides={"horizon": 0.5},
                                     progress=False, plot=False)
    parallel = benchmark.run_benchmark(["still", "random"], ["paper"], [0, 1], tmp_path / "b",
                                       accident_rate=0, overrides={"horizon": 0.5}, workers=2,
                                       progress=False, plot=False)
    for a, b in zip(serial.rows, parallel.rows, strict=True):
        assert a["trace_time_cost"] == b["trace_time_cost"] and a["config"] == b["config"]

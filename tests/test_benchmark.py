"""``tocc benchmark`` on a tiny grid of cells: files, row keys, reuse of finished cells, atomicity,
loud errors for names that do not exist, checkpoints behind ``--trust-checkpoints``, and pool
workers that do not outlive their parent."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from agents import benchmark, benchmark_cells, benchmark_run
from agents.cli import main

SHORT = ["--horizon", "0.5"]   # 50 env steps per episode
# The report (GIFs, index.html) has its own tests in test_report.py.
TINY = ["--policies", "still", "random", "--scenarios", "paper", "--seeds", "0", "1",
        "--accident-rate", "0", "--workers", "1", "--no-report", *SHORT]
KEYS = {"policy", "scenario", "seed", "mean_time_cost", "final_time_cost", "rms_response_time",
        "control_effort", "ms_per_step", "control_period", "config"}


def _rows(out):
    return json.loads((out / "results.json").read_text())


def _count_cells(monkeypatch) -> list:
    """Record every cell the benchmark runs (still running it)."""
    ran = []
    real = benchmark_run.run_cell

    def counting(cell):
        ran.append(cell.key)
        return real(cell)

    monkeypatch.setattr(benchmark_run, "run_cell", counting)
    return ran


def test_tiny_benchmark_writes_every_file(tmp_path, capsys):
    assert main(["benchmark", *[a for a in TINY if a != "--no-report"], "--out", str(tmp_path)]) == 0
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
    assert (tmp_path / "index.html").stat().st_size > 1000
    assert len(list((tmp_path / "gifs").glob("coverage-*.gif"))) == 2   # one per policy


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
    real = benchmark_run.run_cell
    calls = []

    def interrupted(cell):
        calls.append(cell.key)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(cell)

    monkeypatch.setattr(benchmark_run, "run_cell", interrupted)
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


def test_failing_cells_are_reported_and_left_out(tmp_path, monkeypatch, capsys):
    assert main(["benchmark", *TINY, "--policies", "still", "--seeds", "0", "--out", str(tmp_path)]) == 0

    def failing(cell):
        raise RuntimeError("boom")

    monkeypatch.setattr(benchmark_run, "run_cell", failing)
    args = ["benchmark", *TINY, "--policies", "random", "--seeds", "0", "--out", str(tmp_path)]
    assert main(args) == 1
    assert "RuntimeError: boom" in capsys.readouterr().err
    assert [r["policy"] for r in _rows(tmp_path)] == ["still"]


@pytest.mark.parametrize(("option", "name", "allowed"), [
    ("--policies", "gredy", ["did you mean 'greedy'", "fixed_time", "lloyd", "--trust-checkpoints"]),
    ("--scenarios", "papper", ["'paper'", "'randomized-<seed>'"]),
])
def test_an_unknown_name_is_an_error_naming_the_allowed_ones(tmp_path, capsys, monkeypatch,
                                                             option, name, allowed):
    ran = _count_cells(monkeypatch)
    args = ["benchmark", *TINY, "--out", str(tmp_path)]
    args[args.index(option) + 1] = name   # "still random" → "gredy random", "paper" → "papper"
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"{name!r}" in err and all(a in err for a in allowed), err
    assert ran == [] and not (tmp_path / "results.json").exists()   # nothing ran, nothing written


def test_only_the_default_list_skips_agents_whose_extra_is_missing(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(benchmark_cells, "_model_listing",
                        lambda: ((), "ModuleNotFoundError: No module named 'stable_baselines3'"))
    assert benchmark.default_policies() == list(benchmark.ANALYTIC_POLICIES)
    assert "no shipped agents benchmarked" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown policy 'ppo_shared'.*'rl' extra"):
        benchmark.run_benchmark(["ppo_shared"], ["paper"], [0], tmp_path, accident_rate=0)


def test_a_policy_that_cannot_be_built_stops_the_run(tmp_path, monkeypatch, capsys):
    real = benchmark_run.build_policy

    def missing_extra(name, scenario, **kwargs):
        if name == "random":
            raise ImportError("the optional piece is not installed")
        return real(name, scenario, **kwargs)

    monkeypatch.setattr(benchmark_run, "build_policy", missing_extra)
    ran = _count_cells(monkeypatch)
    assert main(["benchmark", *TINY, "--out", str(tmp_path)]) == 2
    assert "policy 'random' cannot be built: ImportError" in capsys.readouterr().err
    assert ran == []


@pytest.fixture
def checkpoint(tmp_path):
    """A copy of the shipped agent where a checkpoint made elsewhere would be."""
    policies = pytest.importorskip("agents.policies")
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    for suffix in (".zip", ".json"):
        shutil.copy(policies.MODELS_DIR / f"ppo_shared{suffix}", folder / f"best{suffix}")
    return folder / "best.zip"


def test_a_checkpoint_needs_trust(tmp_path, checkpoint, capsys):
    args = ["benchmark", *TINY, "--policies", "still", str(checkpoint), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "--trust-checkpoints" in capsys.readouterr().err
    assert not (tmp_path / "o" / "results.json").exists()


def test_a_trusted_checkpoint_is_benchmarked_and_redone_when_it_changes(tmp_path, checkpoint,
                                                                         monkeypatch):
    args = ["benchmark", *TINY, "--policies", "greedy", str(checkpoint), "--trust-checkpoints",
            "--out", str(tmp_path / "o")]
    assert main(args) == 0
    rows = _rows(tmp_path / "o")
    assert [r["policy"] for r in rows] == ["greedy"] * 2 + [str(checkpoint)] * 2
    assert {r["control_period"] for r in rows if r["policy"] == str(checkpoint)} == {0.1}
    ran = _count_cells(monkeypatch)
    assert main(args) == 0 and ran == []
    # Same path, other content (still a valid checkpoint): its rows are recomputed, greedy's not.
    with zipfile.ZipFile(checkpoint, "a") as zf:
        zf.writestr("note.txt", "retrained")
    assert main(args) == 0
    assert ran == [(str(checkpoint), "paper", 0), (str(checkpoint), "paper", 1)]


def test_accident_episodes_are_separate_rows(tmp_path):
    result = benchmark.run_benchmark(["still"], ["paper", "randomized-10000"], [0], tmp_path,
                                     accident_rate=0.5, overrides={"horizon": 0.5},
                                     progress=False, plot=False, report=False)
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
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        benchmark.make_cells(["nope"], ["paper"], [1])
    (tmp_path / "results.json").write_text("{not json")
    assert main(["benchmark", *TINY, "--out", str(tmp_path)]) == 2
    assert "not a benchmark results file" in capsys.readouterr().err


@pytest.mark.slow
def test_worker_processes_give_the_same_rows(tmp_path):
    serial = benchmark.run_benchmark(["still", "random"], ["paper"], [0, 1], tmp_path / "a",
                                     accident_rate=0, overrides={"horizon": 0.5},
                                     progress=False, plot=False, report=False)
    parallel = benchmark.run_benchmark(["still", "random"], ["paper"], [0, 1], tmp_path / "b",
                                       accident_rate=0, overrides={"horizon": 0.5}, workers=2,
                                       progress=False, plot=False, report=False)
    for a, b in zip(serial.rows, parallel.rows, strict=True):
        assert a["trace_time_cost"] == b["trace_time_cost"] and a["config"] == b["config"]


@pytest.mark.slow
def test_worker_processes_load_a_trusted_checkpoint(tmp_path, checkpoint):
    # One cell: one worker pays for importing torch, and it can only load the file if the trust
    # decision reached it.
    result = benchmark.run_benchmark([str(checkpoint)], ["paper"], [0], tmp_path / "o",
                                     accident_rate=0, overrides={"horizon": 0.5}, workers=2,
                                     progress=False, plot=False, report=False,
                                     trust_checkpoints=True)
    assert not result.failures and len(result.rows) == 1


def test_randomized_scenarios_with_a_team_size():
    group, sc = benchmark.scenario_by_name("randomized-10002-n32")
    assert group == "held-out" and sc.n_robots == 32
    assert benchmark.scenario_by_name("randomized-10002-n32")[1] == sc     # deterministic
    assert benchmark.scenario_by_name("randomized-7-n3")[0] == "randomized"
    for bad in ("randomized-10002-n0", "randomized-10002-32", "randomized--n4"):
        with pytest.raises(ValueError, match="randomized-<seed>-n<N>|at least 1 robot"):
            benchmark.scenario_by_name(bad)


_POOL_SCRIPT = '''
import os, sys, time
from agents.imitation import parallel_map

def worker_pid(_):
    return os.getpid()

if __name__ == "__main__":
    with parallel_map(2) as each:
        print(*set(each(worker_pid, range(8))), flush=True)
        time.sleep(120)
'''


def test_pool_workers_exit_when_their_parent_is_killed(tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(_POOL_SCRIPT)
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                              env=env, cwd=tmp_path)
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert pids and parent.pid not in pids
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 20
        alive = pids
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [p for p in pids if _running(p)]
        assert not alive, f"workers {alive} outlived their killed parent"
    finally:
        parent.kill()


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie has exited; only its parent (here init) has not reaped it yet.
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False

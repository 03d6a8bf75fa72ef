"""Real robots in the benchmark: scenario-name modifiers, the robot columns of the rows, the
failure-recovery measure, the ``robots`` table, and that runs without them are unchanged."""

from __future__ import annotations

import csv
import hashlib
import io
import math

import numpy as np
import pytest

import tocc_env
from agents import benchmark, benchmark_cells, benchmark_tables
from agents.benchmark_cells import ROBOT_GROUP, ROBOT_SCENARIOS, scenario_by_name
from agents.cli import main
from agents.recovery import failure_recovery, local_optimum
from baselines import make_policy
from tocc_env.partition import partition
from tocc_env.rollout import Episode, run_episode
from tocc_env.scenarios import paper

SHORT = {"horizon": 0.5}
ROBOT_KEYS = {"collision_steps", "min_separation", "unsolved_filter_steps", "filtered_steps"}
FAILURE_KEYS = {"failure_time", "failure_jump", "recovery_time"}


# ---- scenario names ------------------------------------------------------------------------------
@pytest.mark.parametrize(("name", "fields"), [
    ("paper+unicycle", {"dynamics": "unicycle"}),
    ("paper+r1", {"robot_radius": 1.0}),
    ("paper+r0.5", {"robot_radius": 0.5}),
    ("paper+r1+barrier", {"robot_radius": 1.0, "safety": "barrier"}),
    ("paper+barrier+r1", {"robot_radius": 1.0, "safety": "barrier"}),
    ("paper+range", {"sensing_radius": 15.0, "comm_radius": 30.0}),
    ("paper+sense20", {"sensing_radius": 20.0}),
    ("paper+comm40", {"comm_radius": 40.0}),
    ("paper+sense20+comm40", {"sensing_radius": 20.0, "comm_radius": 40.0}),
    ("paper+fail30", {"failures": [[30.0, 2]]}),          # robot 2 is the fastest (12 m/s)
    ("paper+unicycle+r1+barrier+fail12.5",
     {"dynamics": "unicycle", "robot_radius": 1.0, "safety": "barrier", "failures": [[12.5, 2]]}),
])
def test_modifiers_set_their_fields(name, fields):
    group, sc = scenario_by_name(name)
    assert group == ROBOT_GROUP
    robot = {k: v for k, v in sc.to_dict().items() if k in benchmark_cells.ROBOT_FIELDS}
    assert robot == fields
    # Everything else is the base scenario's.
    assert sc.replace(**{k: getattr(paper(), k) for k in benchmark_cells.ROBOT_FIELDS}) == paper()


def test_modifiers_on_a_randomized_base():
    group, sc = scenario_by_name("randomized-10000-n32+r1+barrier+fail5")
    base_group, base = scenario_by_name("randomized-10000-n32")
    assert (group, base_group) == (ROBOT_GROUP, "held-out")
    assert sc.n_robots == 32 and sc.robot_radius == 1.0 and sc.safety == "barrier"
    assert sc.failures == ((5.0, int(np.argmax(base.speeds_array))),)
    assert sc.replace(robot_radius=0.0, safety="none", failures=()) == base


def test_robot_scenarios_parse_and_stay_out_of_the_defaults():
    for name in ROBOT_SCENARIOS:
        assert scenario_by_name(name)[0] == ROBOT_GROUP
    assert not set(ROBOT_SCENARIOS) & set(benchmark.default_scenarios())
    assert benchmark_cells.has_robot_fields(scenario_by_name("paper+range")[1])
    assert not benchmark_cells.has_robot_fields(paper())


@pytest.mark.parametrize(("name", "match"), [
    ("paper+foo", (r"unknown modifier 'foo'.*unicycle, r<radius>, barrier, range, sense<R>, "
                   r"comm<r>, fail<t>")),
    ("paper+", "unknown modifier ''"),
    ("paper+r", "unknown modifier 'r'"),
    ("paper+rx", "unknown modifier 'rx'"),
    ("paper+accidents", "unknown modifier 'accidents'"),
    ("paper+r1+r2", "at most once"),
    ("paper+range+sense10", "at most once"),
    ("paper+barrier", r"needs a radius modifier 'r<radius>'.*paper\+r1\+barrier"),
    ("paper+fail0", "failures.*> 0"),
    ("papr+r1", "unknown benchmark scenario 'papr'.*modifiers"),
])
def test_bad_modifiers_fail_clearly(name, match):
    with pytest.raises(ValueError, match=match):
        scenario_by_name(name)


def test_plain_configs_are_unchanged():
    """Existing results files must resume: the config hashes of plain cells are as before."""
    cells = benchmark.make_cells(["greedy"], ["paper", "randomized-10000-n32"], [0],
                                 accident_rate=0.2)
    assert [(c.scenario_name, c.config) for c in cells] == [
        ("paper", "bf97d13ccecc"), ("paper+accidents", "b2531e41c194"),
        ("randomized-10000-n32", "f84232c2969f"), ("randomized-10000-n32+accidents", "eeef32c649ac")]


def test_refused_variants_are_left_out_with_a_note(capsys):
    skipped: list = []
    cells = benchmark.make_cells(["greedy", "fixed_time_paper"], ["paper+unicycle", "paper+r1"],
                                 [0], accident_rate=0.2, skipped=skipped)
    keys = {c.key[:2] for c in cells}
    # Unicycles take no accidents; the unsaturated controller cannot drive unicycles.
    assert keys == {("greedy", "paper+unicycle"), ("greedy", "paper+r1"),
                    ("greedy", "paper+r1+accidents"), ("fixed_time_paper", "paper+r1"),
                    ("fixed_time_paper", "paper+r1+accidents")}
    assert [(p, s) for p, s, _ in skipped] == [("*", "paper+unicycle+accidents"),
                                                ("fixed_time_paper", "paper+unicycle")]
    err = capsys.readouterr().err
    assert "paper+unicycle+accidents left out for every policy" in err
    assert "paper+unicycle left out for fixed_time_paper" in err
    assert next(c for c in cells if c.scenario_name == "paper+r1+accidents").group == ROBOT_GROUP


# ---- episodes ------------------------------------------------------------------------------------
def test_plain_episode_is_unchanged():
    """Greedy on the paper's scenario, 50 steps: the traces recorded before robots existed."""
    sc = paper(horizon=0.5)
    ep = run_episode(tocc_env.parallel_env(sc), make_policy("greedy", sc), seed=3)
    np.testing.assert_allclose(ep.time_cost[[0, 10, 50]],
                               [32018.232408764572, 30086.51451631256, 23412.66820627893],
                               rtol=1e-12)
    np.testing.assert_allclose(ep.positions[-1], [
        [12.4502353070145, 22.81447624336681], [81.11383859666677, 63.620262599913445],
        [15.496367515291519, 44.474308890499294], [47.11157918261785, 20.85626234105461]],
        rtol=1e-12)
    np.testing.assert_allclose(ep.velocity.sum(), 1833.5761743041926, rtol=1e-12)
    np.testing.assert_allclose(ep.mass[-1], 5490.407063610108, rtol=1e-12)
    assert ep.steps == 50 and ep.positions.shape == (51, 4, 2)
    # The new fields are neutral.
    assert ep.collisions.shape == (0,) and ep.min_separation.shape == (0,)
    assert np.isinf(ep.failure_times).all() and ep.failure_times.shape == (4,)
    assert ep.unsolved_filter_steps == 0 and ep.filtered_steps == 0
    assert ep.mean_time_cost == float(ep.time_cost[1:].mean())


def test_old_style_episode_construction_still_works():
    ep = Episode(np.zeros(2), np.ones(2), np.zeros((2, 1, 2)), np.zeros((2, 1, 2)),
                 np.zeros((1, 1, 2)), np.ones(2), 0.0, 0.0)
    assert ep.steps == 1 and ep.collisions.size == 0 and ep.filtered_steps == 0


def test_episode_counts_collisions_and_separation():
    sc = paper(horizon=0.5, robot_radius=1.0)
    env = tocc_env.parallel_env(sc)
    ep = run_episode(env, make_policy("greedy", sc), seed=0)
    assert ep.collisions.shape == (51,) and ep.min_separation.shape == (51,)
    assert (int(ep.collisions[-1]), float(ep.min_separation[-1])) == env.sim.separation()
    # From the positions: the least pairwise distance minus 2r, for every recorded state.
    d = np.linalg.norm(ep.positions[:, :, None] - ep.positions[:, None], axis=-1)
    d[:, np.arange(4), np.arange(4)] = np.inf
    np.testing.assert_allclose(ep.min_separation, np.minimum(d.min(axis=(1, 2)) - 2.0, sc.side))
    np.testing.assert_array_equal(ep.collisions, (np.triu(d < 2.0, 1)).sum(axis=(1, 2)))


def test_episode_with_a_failure_acts_for_the_live_agents_only():
    sc = paper(horizon=0.5, failures=[(0.2, 2)])
    env = tocc_env.parallel_env(sc)
    ep = run_episode(env, make_policy("greedy", sc), seed=0)
    assert ep.steps == 50 and ep.positions.shape == (51, 4, 2) and ep.velocity.shape == (50, 4, 2)
    np.testing.assert_array_equal(ep.failure_times, [math.inf, math.inf, 0.2, math.inf])
    after = int(np.searchsorted(ep.times, 0.2))          # first state with robot 2 failed
    assert np.all(ep.positions[after:, 2] == ep.positions[after, 2])     # frozen where it stopped
    assert np.all(ep.velocity[after:, 2] == 0.0)
    assert np.any(ep.positions[after:, 0] != ep.positions[after, 0])     # the others move on
    assert ep.time_cost[after] > ep.time_cost[after - 1]                 # its cell is lost
    assert env.sim.alive.tolist() == [True, True, False, True]


def test_episode_ends_when_every_robot_has_failed():
    sc = paper(horizon=0.5, failures=[(0.1, 0), (0.15, 1), (0.2, 2), (0.25, 3)])
    ep = run_episode(tocc_env.parallel_env(sc), make_policy("greedy", sc), seed=0, frame_every=10,
                     frame_size=64)
    assert ep.steps == 25
    assert len(ep.times) == len(ep.time_cost) == len(ep.mass) == len(ep.positions) == 26
    assert ep.velocity.shape == (25, 4, 2) and np.isfinite(ep.time_cost).all()
    assert len(ep.frames) == 4   # steps 0, 10, 20 and the last state


# ---- failure recovery ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def failed_fastest():
    """The paper's scenario, greedy, the fastest robot (2, 12 m/s) failing at 30 s (horizon
    shortened to 34 s: the team recovers within about 2 s)."""
    sc = paper(failures=[(30.0, 2)], horizon=34.0)
    ep = run_episode(tocc_env.parallel_env(sc), make_policy("greedy", sc), seed=1000)
    return sc, ep


def test_failure_recovery_of_the_fastest_robot(failed_fastest):
    sc, ep = failed_fastest
    rec = failure_recovery(ep, sc, full=True)
    assert rec["failure_time"] == 30.0 and rec["failed_robots"] == [2]
    k = int(np.searchsorted(ep.times, 30.0))
    assert (rec["h_before"], rec["h_after"]) == (ep.time_cost[k - 1], ep.time_cost[k])
    assert rec["jump"] > 0.2   # the 12 m/s robot held a large share of the cover
    assert rec["recovery_time"] is not None and 0 <= rec["recovery_time"] < 4.0
    samples = rec["samples"]
    assert len(samples) == 17 and samples[0]["time"] == ep.times[k]
    for s in samples:
        # The local optimum of the survivors' basin is never above where they are (quadrature).
        assert s["optimum"] <= s["time_cost"] * (1 + 1e-4)
        assert 1 <= s["iterations"] <= 200
    hit = next(s for s in samples if s["time_cost"] <= 1.05 * s["optimum"])
    assert rec["recovery_time"] == pytest.approx(hit["time"] - 30.0)
    assert rec["h_optimum_at_recovery"] == hit["optimum"]
    # Without ``full`` sampling stops at the recovery, with the same answer.
    short = failure_recovery(ep, sc)
    assert short["recovery_time"] == rec["recovery_time"] and len(short["samples"]) <= len(samples)
    # A stricter tolerance takes at least as long.
    strict = failure_recovery(ep, sc, tolerance=0.001, full=True)
    assert strict["recovery_time"] is None or strict["recovery_time"] >= rec["recovery_time"]


def test_local_optimum_is_a_fixed_point_of_the_lloyd_map(failed_fastest):
    sc, ep = failed_fastest
    alive = np.array([True, True, False, True])
    density = sc.risk.grid(ep.times[-1])
    h, p, iterations = local_optimum(ep.positions[-1], sc.speeds_array, density, sc.side, alive)
    assert iterations < 200 and np.all(p[2] == ep.positions[-1, 2])   # the failed one stays
    stats = partition(p, sc.speeds_array, density, sc.side, active=alive)
    assert stats.mass[2] == 0.0 and stats.time_cost == h
    assert np.max(np.hypot(*(stats.centroid[alive] - p[alive]).T)) < 0.05


def test_failure_recovery_needs_a_failure():
    sc = paper(horizon=0.5)
    ep = run_episode(tocc_env.parallel_env(sc), make_policy("still", sc), seed=0)
    with pytest.raises(ValueError, match="no robot failed"):
        failure_recovery(ep, sc)
    with pytest.raises(ValueError, match="tolerance"):
        failure_recovery(ep, sc, tolerance=-1)


# ---- benchmark rows and tables ----------------------------------------------------------------------
def test_tiny_robot_benchmark(tmp_path, capsys):
    result = benchmark.run_benchmark(
        ["greedy", "planner"], ["paper", "paper+r1", "paper+fail0.3", "paper+range"], [0, 1],
        tmp_path, accident_rate=0, overrides=SHORT, progress=False, plot=False, report=False)
    assert not result.failures
    # The planner refuses failures: those cells are left out with a note, not errors.
    assert [k for k, _ in result.skipped] == [("planner", "paper+fail0.3", 0),
                                              ("planner", "paper+fail0.3", 1)]
    assert "note: left out: planner refuses paper+fail0.3" in capsys.readouterr().err
    by = {(r["policy"], r["scenario"], r["seed"]): r for r in result.rows}
    assert len(by) == 14
    plain = by[("greedy", "paper", 0)]
    assert not (ROBOT_KEYS | FAILURE_KEYS) & plain.keys() and plain["group"] == "paper"
    sized = by[("greedy", "paper+r1", 0)]
    assert sized["group"] == ROBOT_GROUP and ROBOT_KEYS <= sized.keys()
    assert sized["collision_steps"] >= 0 and sized["min_separation"] is not None
    assert sized["unsolved_filter_steps"] == sized["filtered_steps"] == 0
    assert not FAILURE_KEYS & sized.keys()
    ranged = by[("greedy", "paper+range", 1)]
    assert ranged["min_separation"] is None and ranged["collision_steps"] == 0
    failed = by[("greedy", "paper+fail0.3", 0)]
    assert FAILURE_KEYS <= failed.keys() and failed["failure_time"] == 0.3
    assert failed["failure_jump"] > 0
    assert failed["recovery_time"] is None or failed["recovery_time"] >= 0
    # The table: the robots section, with the ratio to the same policy on the base scenario.
    table = result.table
    assert f"## {ROBOT_GROUP}: real-robot variants against their base scenario" in table
    ratio = (sum(by[("greedy", "paper+r1", s)]["mean_time_cost"] for s in (0, 1))
             / sum(by[("greedy", "paper", s)]["mean_time_cost"] for s in (0, 1)))
    assert "| greedy | paper+r1 | 2 |" in table and f"| {ratio:.3f} |" in table
    assert "planner on paper+fail0.3" in table
    csv_rows = list(csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text())))
    assert len(csv_rows) == 14 and "collision_steps" in csv_rows[0]
    assert "failure_jump" in csv_rows[0]
    # A rerun reuses every row, and the refused cells stay out.
    again = benchmark.run_benchmark(
        ["greedy", "planner"], ["paper", "paper+r1", "paper+fail0.3", "paper+range"], [0, 1],
        tmp_path, accident_rate=0, overrides=SHORT, progress=False, plot=False, report=False)
    assert again.computed == 0 and again.reused == 14 and again.table == table


def test_barrier_benchmark_from_the_command_line(tmp_path, capsys):
    args = ["benchmark", "--policies", "greedy", "--scenarios", "paper", "paper+r1+barrier",
            "--seeds", "0", "--accident-rate", "0", "--workers", "1", "--no-report",
            "--no-plot", "--horizon", "0.5", "--out", str(tmp_path)]
    assert main(args) == 0, capsys.readouterr().err
    rows = {r["scenario"]: r for r in benchmark.load_rows(tmp_path / "results.json")}
    row = rows["paper+r1+barrier"]
    assert ROBOT_KEYS <= row.keys() and row["unsolved_filter_steps"] >= 0
    assert row["filtered_steps"] >= 0 and row["min_separation"] is not None
    assert "| greedy | paper+r1+barrier | 1 |" in (tmp_path / "table.md").read_text()


def _synthetic_rows() -> list[dict]:
    """Rows as run_cell writes them for ideal-point scenarios (hand-made, deterministic)."""
    rows = []
    for k, policy in enumerate(("still", "fixed_time", "greedy", "planner")):
        for scenario, group in (("paper", "paper"), ("randomized-10000", "held-out")):
            for accidents in (False, True):
                for seed in (0, 1):
                    h = 30000.0 / (1 + k) + 1000.0 * seed + (500.0 if accidents else 0.0)
                    log = ([{"time": 1.0 + seed, "position": [10.0, 20.0], "robot": 0,
                             "dispatch_time": 1.0 + seed, "distance": 20.0,
                             "arrival_time": 4.5 + k + 2 * seed, "response_time": 3.5 + k + seed}]
                           if accidents else [])
                    rows.append({
                        "policy": policy, "scenario": scenario + ("+accidents" if accidents else ""),
                        "group": group, "seed": seed, "config": f"c{k}", "n_robots": 4,
                        "horizon": 60.0, "accident_rate": 0.2 if accidents else 0.0,
                        "saturate": True, "control_period": 0.01,
                        "privileged": policy == "planner", "mean_time_cost": h,
                        "final_time_cost": 0.9 * h, "rms_response_time": h ** 0.5 / 100,
                        "control_effort": 0.5 * k, "ms_per_step": 1.0 + k,
                        "policy_ms_per_step": 0.5, "accidents": len(log),
                        "accidents_reached": len(log), "response_time_mean": None,
                        "response_time_p95": None, "response_time_max": None,
                        "accident_log": log, "trace_time": [0.0, 60.0],
                        "trace_time_cost": [h, 0.9 * h]})
    return rows


def test_tables_without_robots_are_byte_identical():
    """The Markdown table and CSV of a run without robot scenarios, as the code before real
    robots wrote them (sha256 of that code's output for these rows)."""
    rows = _synthetic_rows()
    table = benchmark_tables.format_table(rows, accident_rate=0.2, workers=2)
    assert f"## {ROBOT_GROUP}" not in table and "real robots" not in table
    assert hashlib.sha256(table.encode()).hexdigest() == (
        "50dbeda939c461d13473672bec226a52c6e266fc84fbf7881190d4c44ea0fc7e")
    assert hashlib.sha256(benchmark_tables.rows_to_csv(rows).encode()).hexdigest() == (
        "f51ba487351e16834a1f390e55d216e2001604c42b719d5765a8242057018f3a")
    assert benchmark_tables.summarize_robots(rows) is None


def test_robot_table_lines():
    rows = [r for r in _synthetic_rows() if r["scenario"] == "paper"]
    extra = {"collision_steps": 0, "min_separation": None, "unsolved_filter_steps": 0,
             "filtered_steps": 0}
    for r in [r for r in rows if r["policy"] in ("greedy", "still")]:
        rows.append({**r, "scenario": "paper+r1", "group": ROBOT_GROUP, **extra,
                     "mean_time_cost": 1.02 * r["mean_time_cost"], "min_separation": 3.0})
        rows.append({**r, "scenario": "paper+r1+barrier", "group": ROBOT_GROUP, **extra,
                     "mean_time_cost": 1.01 * r["mean_time_cost"], "collision_steps": 2,
                     "min_separation": -0.25 + r["seed"], "unsolved_filter_steps": 1,
                     "filtered_steps": 10})
        rows.append({**r, "scenario": "paper+fail30", "group": ROBOT_GROUP, **extra,
                     "failure_time": 30.0, "failure_jump": 0.5 + r["seed"],
                     "recovery_time": 2.0 if r["seed"] == 0 else None})
    summary = benchmark_tables.summarize_robots(rows)
    lines = {(line.texts[0], line.texts[1]): line.texts for line in summary.lines}
    names = ("paper+r1", "paper+r1+barrier", "paper+fail30")
    assert set(lines) == {(p, s) for p in ("still", "greedy") for s in names}
    barrier = lines[("greedy", "paper+r1+barrier")]
    assert barrier[2] == "2" and barrier[5] == "1.010" and barrier[6] == f"{1.01 / 1.02:.3f}"
    assert barrier[7:11] == ("4", "-0.25", "2", "20") and barrier[11:] == ("—", "—")
    assert lines[("still", "paper+r1")][5:9] == ("1.020", "—", "0", "3.00")
    failure = lines[("still", "paper+fail30")]
    assert failure[5] == "1.000" and failure[6] == "—" and failure[8] == "—"
    assert failure[11] == "+100.0 %" and failure[12] == "2.00 (1/2)"
    assert set(summary.missing) == {(p, s) for p in ("fixed_time", "planner") for s in names}
    table = benchmark_tables.format_table(rows, accident_rate=0.0)
    assert table.count("## ") == 3 and "fixed_time on paper+fail30" in table
    assert len(table.split("real-robot variants")[1].splitlines()[2].split("|")) == 2 + len(
        benchmark_tables.ROBOT_COLUMNS)

"""Phase 2: the accident process, dispatch of the robot that arrives first, response times."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import tocc_env
from tocc_env import metrics, scenarios
from tocc_env.incidents import Accident, IncidentManager, summarize
from tocc_env.partition import partition

# Coarse and quick: dispatch does not depend on the grid, and a 0.05 s step is exact for it.
FAST = {"dt": 0.05, "resolution": 40, "dwell_time": 0.0, "horizon": 5000.0}


def _zero(env):
    return {a: np.zeros(2, np.float32) for a in env.possible_agents}


def _first_arrival(positions, speeds, sites):
    """(K,) least ‖p_i − q‖ / v_i over robots and (K,) who has it, by plain numpy."""
    t = np.linalg.norm(sites[:, None, :] - positions[None], axis=-1) / speeds[None]
    return t.min(axis=1), t.argmin(axis=1)


def _step_until_reached(env, record, limit=2000):
    actions = _zero(env)
    for _ in range(limit):
        env.step(actions)
        done = env.accident_log[-1]
        if done.resolved:
            return done
    raise AssertionError(f"accident {record} not reached in {limit} steps")


def _flight_time(scenario, offset, t0, speed):
    """Least T with ‖offset − D(t0, T)‖ <= v·T, by plain bisection (independent of the env)."""
    lo, hi = 0.0, 1e3
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.linalg.norm(offset - scenario.disturbance_displacement(t0, mid)) <= speed * mid:
            hi = mid
        else:
            lo = mid
    return hi


# ---- the analytic check -------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_response_time_matches_monte_carlo_first_arrivals(seed):
    sc = scenarios.paper()
    rng = np.random.default_rng(seed)
    positions = rng.uniform(10, 90, size=(4, 2))
    t = float(rng.uniform(0, 60))
    sites = sc.risk.sample(rng, t, 20_000)
    times, _ = _first_arrival(positions, sc.speeds_array, sites)
    ref = metrics.response_time(sc, positions, t)
    assert times.mean() == pytest.approx(ref.mean, rel=0.03)
    assert np.sqrt((times ** 2).mean()) == pytest.approx(ref.rms, rel=0.03)
    assert ref.rms == pytest.approx(np.sqrt(metrics.time_cost(sc, positions, t)
                                            / sc.risk.component_masses(t).sum()), rel=1e-3)


def test_env_dispatch_sends_the_first_arrival_on_a_frozen_configuration():
    """200 accidents from ψ, each answered from the same start: the robot sent is the one that
    gets there first, and it gets there in exactly distance / v (no disturbance)."""
    sc = scenarios.paper(disturbance=0.0, **FAST)
    env = tocc_env.parallel_env(sc)
    rng = np.random.default_rng(5)
    start = rng.uniform(10, 90, size=(4, 2))
    sites = sc.risk.sample(rng, 0.0, 200)
    expected, owner = _first_arrival(start, sc.speeds_array, sites)
    measured = []
    for site, who in zip(sites, owner):
        env.reset(seed=0, options={"positions": start})
        record = env.add_accident(site)
        assert record.robot == who and record.dispatch_time == record.time == 0.0
        done = _step_until_reached(env, record)
        assert np.array_equal(env.positions[who], site)
        measured.append(done.response_time)
        assert done.response_time == pytest.approx(done.distance / sc.speeds[who], rel=1e-12)
    np.testing.assert_allclose(measured, expected, rtol=1e-12)


def test_dispatch_corrects_for_the_disturbance():
    """With d on, the robot still arrives, along the dynamics with ‖u‖ <= v, in the least time."""
    sc = scenarios.paper(**FAST)
    env = tocc_env.parallel_env(sc)
    env.reset(seed=1)
    rng = np.random.default_rng(2)
    period = sc.step_period
    ratios = []
    for site in sc.risk.sample(rng, 0.0, 60):
        record = env.add_accident(site)
        i, v = record.robot, sc.speeds[record.robot]
        least = _flight_time(sc, site - env.positions[i], env.time, v)
        while not env.accident_log[-1].resolved:
            before, t = env.positions[i], env.time
            env.step(_zero(env))
            u = env.sim.velocity[i]
            assert np.linalg.norm(u) <= v * (1 + 1e-9)
            # The recorded velocity is the command that moved it (what control effort sums).
            np.testing.assert_allclose(
                env.positions[i], before + u * period + sc.disturbance_displacement(t, period),
                atol=1e-9)
        done = env.accident_log[-1]
        assert np.array_equal(env.positions[i], site)
        assert done.response_time == pytest.approx(least, abs=1e-8)
        # |d| <= A and ‖∫d‖ <= 2A/ω bound how far d can move the arrival from distance / v.
        bound = 2 * sc.disturbance / sc.disturbance_frequency / v
        assert abs(done.response_time - done.distance / v) <= bound + 1e-9
        ratios.append(done.response_time / (done.distance / v))
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.02)


# ---- the process --------------------------------------------------------------------------------
def _trace(seed, steps=300, **overrides):
    env = tocc_env.parallel_env("paper", accident_rate=2.0, dt=0.02, horizon=6.0, resolution=50,
                                **overrides)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    positions = []
    for _ in range(steps):
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
        positions.append(env.positions)
    return np.array(positions), list(env.accident_log)


def test_seeded_determinism_with_accidents():
    pos_a, log_a = _trace(7)
    pos_b, log_b = _trace(7)
    assert len(log_a) >= 3 and any(a.resolved for a in log_a)
    assert np.array_equal(pos_a, pos_b) and log_a == log_b
    _, log_c = _trace(8)
    assert [a.time for a in log_c] != [a.time for a in log_a]


def test_accidents_are_poisson_in_time_and_independent_of_the_step():
    log = _trace(3, steps=300)[1]
    skipped = _trace(3, steps=150, frame_skip=2)[1]
    assert [(a.time, a.position) for a in log] == [(a.time, a.position) for a in skipped]
    env = tocc_env.parallel_env("paper", accident_rate=0.0, horizon=3.0)
    env.reset(seed=3)
    start = env.positions
    env_on = tocc_env.parallel_env("paper", accident_rate=2.0, horizon=3.0)
    env_on.reset(seed=3)
    assert np.array_equal(env_on.positions, start)   # accidents draw from their own stream
    # Gaps are exponential with mean 1/λ: over many draws the mean and the CV match.
    manager = IncidentManager(scenarios.paper(accident_rate=4.0), np.random.default_rng(0))
    manager.advance(np.full((4, 2), 50.0), np.zeros((4, 2)), 0.0, 500.0)
    gaps = np.diff([0.0] + [a.time for a in manager.log])
    assert len(gaps) == pytest.approx(2000, rel=0.1)
    assert gaps.mean() == pytest.approx(0.25, rel=0.06)
    assert gaps.std() / gaps.mean() == pytest.approx(1.0, rel=0.08)


def test_busy_team_queues_accidents_and_counts_from_occurrence():
    sc = scenarios.Scenario(speeds=(10.0,), initial_positions=((50.0, 50.0),), dt=0.05,
                            resolution=20, dwell_time=1.0, horizon=100.0)
    env = tocc_env.parallel_env(sc)
    env.reset(seed=0)
    first = env.add_accident((80.0, 50.0))
    second = env.add_accident((80.0, 90.0))
    assert first.robot == 0 and second.robot is None and env.accident_log[1] == second
    assert env.sim.frame(64).shape == (64, 64, 3)   # open sites are drawn
    actions = _zero(env)
    while not env.accident_log[1].resolved:
        env.step(actions)
    a, b = env.accident_log
    assert a.response_time == pytest.approx(3.0, abs=1e-9)
    assert b.dispatch_time == pytest.approx(a.arrival_time + sc.dwell_time, abs=sc.dt + 1e-9)
    assert b.response_time == pytest.approx(b.dispatch_time + 4.0, abs=1e-9)
    summary = env.accident_summary()
    assert summary == {"count": 2, "resolved": 2, "mean": pytest.approx(np.mean([3.0, b.response_time])),
                       "p95": pytest.approx(np.percentile([3.0, b.response_time], 95)),
                       "worst": pytest.approx(b.response_time)}


def test_summarize_and_records():
    assert summarize([])["count"] == 0 and math.isnan(summarize([])["mean"])
    log = [Accident(0.0, (1.0, 2.0)), Accident(1.0, (3.0, 4.0), 0, 1.0, 5.0, 1.5, 0.5)]
    assert summarize(log) == {"count": 2, "resolved": 1, "mean": 0.5, "p95": 0.5, "worst": 0.5}
    assert log[1].to_dict()["position"] == [3.0, 4.0] and not log[0].resolved


# ---- what the robots see and do -----------------------------------------------------------------
def test_dispatched_robot_ignores_its_action_is_flagged_and_leaves_the_partition():
    runs = {}
    for push in (0.0, 1.0):
        env = tocc_env.parallel_env("paper", **FAST)
        obs, _ = env.reset(seed=4)
        record = env.add_accident((50.0, 50.0))
        i = record.robot
        actions = {a: np.full(2, push, np.float32) for a in env.possible_agents}
        obs, _, _, _, infos = env.step(actions)
        runs[push] = env.positions[i]
        flags = env.layout.unpack(np.stack(list(obs.values())), side=100.0,
                                  speeds=env.scenario.speeds_array,
                                  horizon=env.scenario.horizon)["dispatched"]
        assert flags.tolist() == [float(k == i) for k in range(4)]
        assert infos[f"robot_{i}"]["dispatched"] and infos[f"robot_{i}"]["accident_id"] == 0
        assert env.accident_log[infos[f"robot_{i}"]["accident_id"]] == record
        assert all(infos[a]["accident_id"] == -1 for a in env.possible_agents if a != f"robot_{i}")
        assert env.state()[6 * 4 + i] == 1.0
        st = env.sim.stats
        ref = partition(env.positions, env.scenario.speeds_array, env.sim.density, 100.0,
                        active=np.arange(4) != i)
        assert infos[f"robot_{i}"]["mass"] == 0.0
        np.testing.assert_array_equal(st.mass, ref.mass)
        assert st.total_mass == pytest.approx(
            partition(env.positions, env.scenario.speeds_array, env.sim.density, 100.0).total_mass)
        _step_until_reached(env, record)
    np.testing.assert_array_equal(runs[0.0], runs[1.0])
    # dwell_time 0: back to coverage at the end of the arrival step.
    assert not env.sim.dispatched.any()
    obs, *_ = env.step(_zero(env))
    assert env.sim.stats.mass[i] > 0


def test_resolved_accidents_are_in_the_infos_of_their_step():
    env = tocc_env.parallel_env("paper", **FAST)
    env.reset(seed=0)
    record = env.add_accident((20.0, 20.0))
    seen = []
    while not env.accident_log[0].resolved:
        *_, infos = env.step(_zero(env))
        seen.append(infos["robot_0"]["accidents_reached"])
    assert all(s == 0 for s in seen[:-1]) and seen[-1] == 1
    assert env.accident_log[0].robot == record.robot


def test_dispatch_in_partition_keeps_the_robot_in():
    env = tocc_env.parallel_env("paper", **FAST, dispatch_in_partition=True)
    env.reset(seed=4)
    i = env.add_accident((50.0, 50.0)).robot
    *_, infos = env.step(_zero(env))
    assert env.sim.dispatched[i] and infos[f"robot_{i}"]["mass"] > 0


def test_marginal_reward_keeps_a_sole_remaining_robot_finite():
    env = tocc_env.parallel_env("paper", reward="marginal", speeds=[8.0, 10.0], **FAST)
    env.reset(seed=0)
    env.add_accident((50.0, 50.0))
    _, rewards, *_ = env.step(_zero(env))
    assert all(math.isfinite(r) for r in rewards.values())


def test_gymnasium_info_carries_accidents():
    import gymnasium
    env = gymnasium.make("tocc_env/Coverage-v0", scenario="paper", accident_rate=1.0, dt=0.05,
                         resolution=40, horizon=20.0)
    env.reset(seed=0)
    reached = 0
    for _ in range(400):
        *_, info = env.step(np.zeros((4, 2), np.float32))
        reached += info["accidents_reached"]
        answering = info["accident_id"][info["dispatched"]]
        assert all(env.unwrapped.accident_log[k].robot is not None for k in answering)
    assert info["dispatched"].dtype == bool and info["accident_id"].dtype == np.int64
    log = env.unwrapped.accident_log
    assert reached > 0 and reached == sum(a.resolved for a in log)


# ---- API, pickling, errors ----------------------------------------------------------------------
def test_parallel_api_with_accidents():
    env = tocc_env.parallel_env("paper", accident_rate=0.5, horizon=0.5)
    parallel_api_test(env, num_cycles=60)
    busy = tocc_env.parallel_env("paper", accident_rate=20.0, horizon=1.0)
    parallel_api_test(busy, num_cycles=120)
    assert len(busy.accident_log) > 4


def test_pickled_env_continues_identically_mid_flight():
    env = tocc_env.parallel_env("paper", accident_rate=3.0, horizon=2.0)
    env.reset(seed=2)
    for _ in range(50):
        env.step(_zero(env))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(100):
        env.step(_zero(env))
        clone.step(_zero(clone))
    assert np.array_equal(env.positions, clone.positions) and env.accident_log == clone.accident_log


@pytest.mark.parametrize("field, value", [("accident_rate", -0.1), ("dwell_time", -1.0),
                                          ("accident_rate", math.nan)])
def test_bad_scenario_fields(field, value):
    with pytest.raises(ValueError, match=field):
        scenarios.paper(**{field: value})


@pytest.mark.parametrize("site, match", [((101.0, 5.0), "outside Q"), ((-1.0, 5.0), "outside Q"),
                                         ((math.nan, 5.0), "finite"), ((1.0, 2.0, 3.0), "pair")])
def test_bad_accident_positions(site, match):
    env = tocc_env.parallel_env("paper", horizon=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.add_accident((50.0, 50.0))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.add_accident(site)
    assert env.accident_log == []


def test_disturbance_faster_than_a_robot_is_rejected():
    with pytest.raises(ValueError, match="faster than the disturbance"):
        tocc_env.parallel_env("paper", disturbance=9.0, accident_rate=0.1).reset(seed=0)


def test_response_time_study_writes_figure_and_summary(tmp_path):
    import json

    from agents.response_times import response_time_study
    from tocc_env.policy import RandomPolicy, StillPolicy

    sc = scenarios.paper(accident_rate=1.0, dt=0.1, resolution=30, horizon=20.0)
    results = response_time_study({"still": StillPolicy(sc), "random": RandomPolicy(sc)}, sc,
                                  tmp_path, episodes=2)
    body = json.loads((tmp_path / "response_times.json").read_text())
    assert set(body["policies"]) == {"still", "random"} and body["seeds"] == [0, 1]
    for name, r in results.items():
        assert r.summary["resolved"] == len(body["policies"][name]["response_times"]) > 0
    assert (tmp_path / "response_times.png").stat().st_size > 10_000
    assert "| still |" in (tmp_path / "response_times.md").read_text()
    with pytest.raises(ValueError, match="accident_rate"):
        response_time_study({"still": StillPolicy(sc)}, sc.replace(accident_rate=0.0), tmp_path)

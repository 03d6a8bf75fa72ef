"""Real robots in the envs: failures, unicycles, the safety filter, limited ranges, all combined."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import tocc_env
from baselines import GreedyCentroidController, make_policy
from tocc_env import scenarios
from tocc_env.policy import StillPolicy
from tocc_env.rollout import run_episode
from tocc_env.unicycle import advance_unicycle

SHORT = {"horizon": 0.5}
COMBINED = {"dynamics": "unicycle", "robot_radius": 1.0, "safety": "barrier",
            "sensing_radius": 15.0, "comm_radius": 30.0, "failure_rate": 0.5}


def _still(env):
    return {a: np.zeros(2, dtype=np.float32) for a in env.agents}


def _rollout(env, seed, steps, policy=None):
    obs, _ = env.reset(seed=seed)
    trace = []
    for _ in range(steps):
        if not env.agents:
            break
        chosen = policy(obs) if policy else {a: np.full(2, 0.3, np.float32) for a in env.agents}
        actions = {a: chosen[a] for a in env.agents}   # a robot that just failed acts no more
        obs, rew, *_ = env.step(actions)
        trace.append((sorted(obs), [obs[a].tobytes() for a in sorted(obs)],
                      [rew[a] for a in sorted(rew)], env.positions.tobytes()))
    return trace


# ---- failures ----------------------------------------------------------------------------------
@pytest.mark.parametrize("changes", [{"failures": [(0.2, 2), (0.3, 0)]}, {"failure_rate": 2.0},
                                     {"failures": [(0.1, 1)], "reward": "marginal"}])
def test_parallel_api_with_failures(changes):
    changes = dict(changes)
    reward = changes.pop("reward", "team")
    env = tocc_env.parallel_env("paper", reward=reward, **SHORT, **changes)
    parallel_api_test(env, num_cycles=60)


def test_a_failed_robot_stops_leaves_the_partition_and_the_agent_set():
    env = tocc_env.parallel_env("paper", failures=[(0.25, 2)], horizon=1.0)
    obs, _ = env.reset(seed=3)
    ended = None
    for k in range(100):
        actions = {a: np.array([0.6, -0.4], np.float32) for a in env.agents}
        obs, _, term, trunc, infos = env.step(actions)
        if "robot_2" in term:
            assert term["robot_2"] == (k == 24) and infos["robot_2"]["failed"] == (k == 24)
            if term["robot_2"]:
                ended, where = k, env.positions[2]
        else:
            assert "robot_2" not in obs and "robot_2" not in env.agents
            assert np.array_equal(env.positions[2], where)      # it stays where it stopped
            assert env.sim.stats.mass[2] == 0.0                   # and covers nothing
    assert ended == 24
    assert not any(term.values()) and all(trunc.values()) and env.agents == []
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step({})


def test_actions_for_a_failed_robot_are_refused_by_name():
    env = tocc_env.parallel_env("paper", failures=[(0.01, 1)], **SHORT)
    env.reset(seed=0)
    env.step({a: np.zeros(2) for a in env.agents})
    assert env.agents == ["robot_0", "robot_2", "robot_3"]
    with pytest.raises(ValueError, match=r"robot_1.*failed"):
        env.step({a: np.zeros(2) for a in env.possible_agents})
    with pytest.raises(ValueError, match="missing actions"):
        env.step({"robot_0": np.zeros(2)})


def test_when_every_robot_fails_the_episode_terminates():
    sc = scenarios.paper(failures=[(0.05, 0), (0.05, 1), (0.1, 2), (0.1, 3)], **SHORT)
    env = tocc_env.parallel_env(sc)
    env.reset(seed=0)
    for _ in range(5):
        env.step(_still(env))
    assert set(env.agents) == {"robot_2", "robot_3"}
    for _ in range(5):
        _, _, term, _, _ = env.step(_still(env))
    assert term == {"robot_2": True, "robot_3": True} and env.agents == []
    assert math.isfinite(env.sim.time_cost) and env.sim.time_cost > 0
    gym_env = gymnasium.make("tocc_env/Coverage-v0", scenario=sc)
    gym_env.reset(seed=0)
    for k in range(10):
        _, _, terminated, truncated, info = gym_env.step(np.zeros((4, 2), np.float32))
        assert terminated == (k == 9) and not truncated
    assert info["failed"].all()


def test_failure_rate_is_seeded_and_leaves_other_draws_alone():
    env = tocc_env.parallel_env("paper", failure_rate=0.05)
    env.reset(seed=5)
    times = env.sim.team.schedule.times.copy()
    start = env.positions
    env.reset(seed=5)
    assert np.array_equal(env.sim.team.schedule.times, times)
    env.reset(seed=6)
    assert not np.array_equal(env.sim.team.schedule.times, times)
    plain = tocc_env.parallel_env("paper")
    plain.reset(seed=5)
    assert np.array_equal(plain.positions, start)   # the failure stream is a child stream


def test_dispatch_skips_failed_robots_and_requeues_their_accident():
    env = tocc_env.parallel_env("paper", failures=[(0.05, 0), (0.3, 1)], horizon=12.0)
    env.reset(seed=0, options={"positions": [[10, 10], [50, 50], [90, 90], [90, 10]]})
    for _ in range(5):
        env.step(_still(env))
    sent = env.add_accident((12.0, 12.0))        # next to failed robot 0
    assert sent.robot == 1                        # the nearest robot that still works
    while env.time < 0.35:                        # robot 1 fails on its way at 0.3 s
        env.step(_still(env))
    assert env.accident_log[0].robot in (2, 3)    # and someone else goes instead
    while env.agents and env.accident_log[0].response_time is None:
        env.step(_still(env))
    assert env.accident_log[0].response_time > 0.3


# ---- unicycles ---------------------------------------------------------------------------------
def test_unicycle_env_moves_by_exact_arcs_and_observes_its_heading():
    env = tocc_env.parallel_env("paper", dynamics="unicycle", **SHORT)
    parallel_api_test(env, num_cycles=60)
    obs, _ = env.reset(seed=1)
    sc, sim = env.scenario, env.sim
    heading = sim.team.headings.copy()
    view = env.layout.unpack(np.stack([obs[a] for a in env.agents]), side=sc.side,
                             speeds=sc.speeds_array, horizon=sc.horizon)
    assert np.allclose(view["heading"], heading, atol=1e-6)
    act = np.array([[1.0, 0.5], [0.2, -1.0], [-0.5, 0.0], [0.0, 1.0]])
    before = env.positions
    env.step({a: act[i] for i, a in enumerate(env.agents)})
    _, want, want_heading = advance_unicycle(act, sc.speeds_array, sc.max_turn_rate, True, before,
                                             heading, sc.step_period,
                                             sc.disturbance_displacement(0.0, sc.step_period),
                                             sc.side)
    assert np.array_equal(env.positions, want) and np.array_equal(sim.team.headings, want_heading)


def test_greedy_drives_unicycles_nearly_as_well_as_points():
    point = tocc_env.parallel_env("paper", horizon=20.0)
    uni = tocc_env.parallel_env("paper", dynamics="unicycle", horizon=20.0)
    h_point = run_episode(point, GreedyCentroidController(point.scenario), seed=1001)
    h_uni = run_episode(uni, GreedyCentroidController(uni.scenario), seed=1001)
    assert h_uni.mean_time_cost < 1.1 * h_point.mean_time_cost


# ---- collisions and the barrier ----------------------------------------------------------------
def test_collision_infos_and_the_barrier_filter():
    crowd = scenarios.randomized(10000, n_robots=32, horizon=3.0, robot_radius=1.0)
    counts = {}
    for safety in ("none", "barrier"):
        env = tocc_env.parallel_env(crowd.replace(safety=safety))
        policy = GreedyCentroidController(env.scenario)
        obs, infos = env.reset(seed=2)
        assert {"collisions", "min_separation"} <= infos["robot_0"].keys()
        worst, hits = np.inf, 0
        while env.agents:
            obs, _, _, _, infos = env.step(policy(obs))
            hits += infos["robot_0"]["collisions"] > 0
            worst = min(worst, infos["robot_0"]["min_separation"])
        counts[safety] = (hits, worst, env.sim.team.unsolved_steps if env.sim.team else 0)
    assert counts["none"][0] > 0                   # greedy alone runs robots into each other
    assert counts["barrier"][0] == 0 and counts["barrier"][1] >= 0.0 and counts["barrier"][2] == 0
    plain = tocc_env.parallel_env("paper", **SHORT)
    assert "collisions" not in plain.reset(seed=0)[1]["robot_0"]


def test_barrier_filter_on_unicycles_keeps_them_apart():
    sc = scenarios.randomized(3, n_robots=16, horizon=4.0, dynamics="unicycle", robot_radius=1.0,
                              safety="barrier")
    env = tocc_env.parallel_env(sc)
    policy = GreedyCentroidController(sc)
    obs, _ = env.reset(seed=4)
    while env.agents:
        obs, _, _, _, infos = env.step(policy(obs))
        assert infos["robot_0"]["collisions"] == 0


# ---- limited ranges ----------------------------------------------------------------------------
def test_no_observation_entry_depends_on_anything_out_of_range():
    far_object = tocc_env.risk.RiskObject(4.0, 1.0, tocc_env.paths.LinearPath((90.0, 90.0),
                                                                              (0.0, 0.0)))
    base = scenarios.paper(sensing_radius=15.0, comm_radius=30.0, horizon=1.0)
    start = np.array([[20.0, 20.0], [35.0, 25.0], [80.0, 80.0], [70.0, 30.0]])
    moved = start.copy()
    moved[2] = [60.0, 85.0]          # robot 2: out of robot 0's and robot 1's range, before and after
    variants = [(base, start), (base, moved),
                (base.replace(objects=base.objects + (far_object,)), start)]
    seen = []
    for sc, positions in variants:
        env = tocc_env.parallel_env(sc, risk_patch=5, n_neighbors=3)
        obs, _ = env.reset(seed=0, options={"positions": positions})
        seen.append([obs[a].copy() for a in ("robot_0", "robot_1")])
    for other in seen[1:]:
        for mine, theirs in zip(seen[0], other):
            assert np.array_equal(mine, theirs)
    full = tocc_env.parallel_env(scenarios.paper(horizon=1.0))
    obs_full, _ = full.reset(seed=0, options={"positions": start})
    assert not np.array_equal(obs_full["robot_0"], seen[0][0])   # the limits do change it


def test_range_limited_greedy_runs_on_what_it_senses():
    env = tocc_env.parallel_env("paper", sensing_radius=15.0, comm_radius=30.0, horizon=5.0)
    ep = run_episode(env, make_policy("greedy", env.scenario), seed=1001)
    still = run_episode(env, StillPolicy(env.scenario), seed=1001)
    assert ep.mean_time_cost < still.mean_time_cost


# ---- everything at once ------------------------------------------------------------------------
def test_everything_combined_passes_the_api_test_and_is_deterministic():
    family = scenarios.RandomizedFamily(6, dict(COMBINED, horizon=1.0))
    parallel_api_test(tocc_env.parallel_env(family), num_cycles=100)
    sc = scenarios.randomized(11, n_robots=6, horizon=2.0, **COMBINED)
    policy = GreedyCentroidController(sc)
    a = _rollout(tocc_env.parallel_env(sc), 9, 200, policy)
    b = _rollout(tocc_env.parallel_env(sc), 9, 200, policy)
    assert a == b and len(a) > 10


# ---- batched forms -----------------------------------------------------------------------------
@pytest.mark.parametrize("changes", [{"dynamics": "unicycle"},
                                     {"robot_radius": 1.0, "safety": "barrier"},
                                     {"sensing_radius": 15.0, "comm_radius": 30.0}])
def test_vector_env_runs_real_robots_world_by_world_as_sync_does(changes):
    runs = []
    for mode in ("vector_entry_point", "sync"):
        env = gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=2, vectorization_mode=mode,
                                 horizon=0.2, **changes)
        obs, _ = env.reset(seed=0)
        for _ in range(25):
            obs, rew, *_ = env.step(np.full((2, 4, 2), 0.2, np.float32))
        runs.append((obs, rew))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


def test_batched_forms_refuse_failures_by_name():
    with pytest.raises(ValueError, match="failures.*parallel_env"):
        gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=2, failure_rate=0.1)


def test_barrier_keeps_robots_off_a_failed_robot_without_unsolved_steps():
    # Seed 1000: after robot 2 fails, robot 0's centroid lies beyond it, so greedy drives robot 0
    # into the failed robot; the filter must stop it short, solving every step.
    sc = scenarios.paper(robot_radius=1.0, safety="barrier", failures=[(30.0, 2)], horizon=50.0)
    env = tocc_env.parallel_env(sc)
    policy = GreedyCentroidController(sc)
    obs, _ = env.reset(seed=1000)
    least = np.inf
    while env.agents:
        obs, _, _, _, infos = env.step(policy({a: obs[a] for a in env.agents}))
        least = min(least, infos["robot_0"]["min_separation"])
    assert env.sim.team.filtered_steps > 0 and env.sim.team.unsolved_steps == 0
    assert 0.0 <= least < 1.0


def test_vector_env_infos_count_collisions_like_the_single_env():
    sc = scenarios.randomized(10000, n_robots=32, horizon=0.3, robot_radius=1.0)
    vec = gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=2, scenario=sc)
    single = gymnasium.make("tocc_env/Coverage-v0", scenario=sc)
    vec.reset(seed=[3, 4])
    single.reset(seed=3)
    action = np.full((32, 2), 0.7, np.float32)
    for _ in range(30):
        _, _, _, _, infos = vec.step(np.stack([action, action]))
        *_, info = single.step(action)
        assert infos["collisions"][0] == info["collisions"]
        assert infos["min_separation"][0] == info["min_separation"]

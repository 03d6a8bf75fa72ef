"""Worlds with obstacles through the env shells: API, determinism, walls, metrics, controllers."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import tocc_env
from baselines import make_policy
from tocc_env import metrics
from tocc_env.geodesic import descent_points
from tocc_env.rollout import run_episode
from tocc_env.scenario import Scenario
from tocc_env.scenarios import RandomizedFamily, get, paper
from tocc_env.vector_env import CoverageSimLoop, coverage_worlds

MAPS = ("warehouse", "campus", "harbour")
# A wall with a gap: robots on either side reach each other's side only round its ends.
WALL = (((20.0, 48.0), (80.0, 48.0), (80.0, 52.0), (20.0, 52.0)),)


@pytest.mark.parametrize("name", MAPS)
def test_parallel_api_on_each_map(name):
    parallel_api_test(tocc_env.parallel_env(name, horizon=1.0), num_cycles=60)


def test_parallel_api_on_the_obstacle_family_with_accidents_and_the_marginal_reward():
    family = RandomizedFamily(3, {"horizon": 1.0, "accident_rate": 2.0}, obstacles=True)
    parallel_api_test(tocc_env.parallel_env(family, reward="marginal"), num_cycles=60)


def _trace(env, seed, steps=150):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        acts = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, *_ = env.step(acts)
        out.append((env.sim.positions.copy(), env.sim.time_cost,
                    np.stack(list(obs.values())).copy()))
        if not env.agents:
            break
    return out


def test_the_same_seed_gives_the_same_trajectory_to_the_bit():
    a = _trace(tocc_env.parallel_env("campus", accident_rate=0.5), 7)
    b = _trace(tocc_env.parallel_env("campus", accident_rate=0.5), 7)
    for (pa, ha, oa), (pb, hb, ob) in zip(a, b):
        assert np.array_equal(pa, pb) and ha == hb and np.array_equal(oa, ob)


@pytest.mark.parametrize("name", MAPS)
def test_robots_never_end_a_step_in_an_obstacle_even_pushed_by_the_disturbance(name):
    # Random full-speed commands and a disturbance of 0.9 m/s push robots into walls all the time.
    env = tocc_env.parallel_env(name, disturbance=0.9, horizon=6.0, frame_skip=5)
    free = env.scenario.free_space
    for seed in range(2):
        for positions, *_ in _trace(env, seed, steps=env.scenario.max_steps):
            assert free.contains(positions).all()


def test_starts_are_drawn_in_free_space_and_positions_in_obstacles_are_refused():
    env = tocc_env.parallel_env("warehouse")
    for seed in range(20):
        env.reset(seed=seed)
        assert env.scenario.free_space.contains(env.sim.positions).all()
    rack = np.mean(env.scenario.obstacles[0], axis=0)
    with pytest.raises(ValueError, match=r"robot 0 .* is inside obstacles\[0\]"):
        env.reset(options={"positions": np.vstack([rack, [[5, 5], [5, 95], [95, 5]]])})


def test_env_time_cost_and_cells_match_the_public_metrics():
    env = tocc_env.parallel_env(paper(obstacles=WALL))
    env.reset(seed=3)
    for _ in range(20):
        env.step({a: np.array([0.3, -0.7], np.float32) for a in env.agents})
    sim = env.sim
    st = metrics.cells(env.scenario, sim.positions, sim.time)
    assert metrics.time_cost(env.scenario, sim.positions, sim.time) == pytest.approx(sim.time_cost,
                                                                                      rel=1e-12)
    assert np.array_equal(st.labels, sim.stats.labels)
    rt = metrics.response_time(env.scenario, sim.positions, sim.time)
    assert rt.rms == pytest.approx(sim.rms_response_time, rel=1e-12)
    assert rt.mean <= rt.rms
    infos = sim.robot_infos()
    assert np.allclose([i["centroid"] for i in infos], sim.stats.centroid)


def test_a_robot_behind_the_wall_is_further_than_the_straight_line():
    sc = paper(obstacles=WALL)
    pos = np.array([[50.0, 40.0], [50.0, 60.0], [5.0, 5.0], [95.0, 95.0]])
    euclid = metrics.response_time(paper(), pos, 0.0)
    geodesic = metrics.response_time(sc, pos, 0.0)
    assert geodesic.mean > euclid.mean


def test_observed_centroids_are_the_descent_points_and_the_centroids_where_all_is_in_sight():
    env = tocc_env.parallel_env(paper(obstacles=WALL))
    obs, _ = env.reset(seed=1, options={"positions": [[50, 40], [50, 60], [10, 90], [90, 10]]})
    sim, layout = env.sim, env.sim.layout
    decoded = layout.unpack(np.stack([obs[a] for a in env.agents]), side=100.0,
                            speeds=sim.scenario.speeds_array, horizon=60.0)
    target = descent_points(sim.stats, sim.positions, sim.scenario.speeds_array)
    assert np.allclose(decoded["centroid"], target, atol=1e-4)
    # Eq. (10) holds exactly with the descent point in the centroid's place.
    grad = 2 / sim.scenario.speeds_array[:, None] ** 2 * sim.stats.mass[:, None] * (
        sim.positions - target)
    assert np.allclose(grad, sim.stats.gradient, rtol=1e-9, atol=1e-9)
    # With no obstacle in the way of any cell, the descent point is the centroid.
    open_env = tocc_env.parallel_env(paper(obstacles=(((0.0, 0.0), (3.0, 0.0), (0.0, 3.0)),)))
    open_env.reset(seed=0, options={"positions": [[60, 60], [70, 80], [80, 60], [90, 90]]})
    st = open_env.sim.stats
    seen = st.labels >= 0
    assert seen.sum() > 0.99 * seen.size
    near = descent_points(st, open_env.sim.positions, open_env.scenario.speeds_array)
    assert np.allclose(near, st.centroid, atol=1e-9)


@pytest.mark.slow
def test_coverage_controllers_end_below_still_on_the_warehouse():
    final = {}
    for name in ("still", "lloyd", "greedy", "fixed_time"):
        env = tocc_env.parallel_env("warehouse", horizon=20.0)
        ep = run_episode(env, make_policy(name, env.scenario), seed=1001)
        final[name] = ep.mean_time_cost
    for name in ("lloyd", "greedy", "fixed_time"):
        assert final[name] < 0.7 * final["still"], final
    assert final["fixed_time"] < final["lloyd"], final


def test_vector_env_runs_obstacle_worlds_world_by_world_as_sync_does():
    assert isinstance(coverage_worlds(get("harbour"), 2), CoverageSimLoop)
    runs = []
    for mode in ("vector_entry_point", "sync"):
        env = gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=2, vectorization_mode=mode,
                                 scenario="harbour", horizon=0.2)
        obs, _ = env.reset(seed=0)
        for _ in range(20):
            obs, rew, *_ = env.step(np.full((2, 4, 2), 0.5, np.float32))
        runs.append((obs, rew))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])


def test_gymnasium_env_runs_a_map():
    env = gymnasium.make("tocc_env/Coverage-v0", scenario="campus", max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(5):
        _, reward, _, trunc, _ = env.step(env.action_space.sample())
    assert np.isfinite(reward) and trunc


def test_obstacles_round_trip_through_dict_and_toml(tmp_path):
    sc = get("harbour")
    assert Scenario.from_dict(sc.to_dict()) == sc
    path = tmp_path / "wall.toml"
    path.write_text('speeds = [8.0, 10.0]\n'
                    'obstacles = [[[20, 48], [80, 48], [80, 52], [20, 52]]]\n'
                    'area = [[0, 0], [100, 0], [100, 100], [50, 100], [0, 60]]\n')
    loaded = Scenario.from_toml(path)
    assert loaded.obstacles == WALL and loaded.geodesic
    assert loaded.area[-1] == (0.0, 60.0)


def test_defaults_leave_the_plain_data_unchanged():
    assert {"area", "obstacles", "allow_disconnected", "risk_zones",
            "risk_raster"}.isdisjoint(paper().to_dict())
    assert not paper().geodesic and not paper().static_risk
    assert paper().replace(side=200.0).area[2] == (200.0, 200.0)


def test_range_limits_with_obstacles_are_refused_by_name():
    with pytest.raises(ValueError, match="sensing_radius"):
        paper(obstacles=WALL, sensing_radius=20.0)


def test_the_planner_flies_round_obstacles_within_top_speed():
    sc = get("warehouse", horizon=8.0)
    env = tocc_env.parallel_env(sc)
    ep = run_episode(env, make_policy("planner", sc, replan_period=2.0, restarts=4), seed=1001)
    speed = np.hypot(ep.velocity[..., 0], ep.velocity[..., 1]) / sc.speeds_array
    assert speed.max() <= 1.0 + 1e-9
    assert sc.free_space.contains(ep.positions).all()
    still = run_episode(tocc_env.parallel_env(sc), make_policy("still", sc), seed=1001)
    assert ep.mean_time_cost < still.mean_time_cost


def test_torchrl_env_runs_a_map():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from tocc_env.torchrl import CoverageTorchEnv
    env = CoverageTorchEnv("warehouse", num_envs=2)
    check_env_specs(env)
    assert env.rollout(5)["next", "agents", "reward"].shape[:2] == (2, 5)

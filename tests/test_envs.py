"""The PettingZoo and Gymnasium shells: API conformance, determinism, errors, spaces, pickling."""

from __future__ import annotations

import pickle

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test, parallel_api_test

import tocc_env
from tocc_env import scenarios

SHORT = {"horizon": 0.5}   # 50 steps: keeps the API tests quick


def _params():
    yield pytest.param(scenarios.paper(**SHORT), id="paper")
    for seed in (1, 2):
        yield pytest.param(scenarios.randomized(seed, **SHORT), id=f"randomized-{seed}")


@pytest.mark.parametrize("scenario", list(_params()))
def test_parallel_api(scenario):
    env = tocc_env.parallel_env(scenario)
    parallel_api_test(env, num_cycles=60)


def test_parallel_api_with_options():
    env = tocc_env.parallel_env("paper", reward="marginal", risk_patch=5, n_neighbors=2, **SHORT)
    parallel_api_test(env, num_cycles=60)
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"].shape == (env.layout.size,)


def test_aec_api():
    api_test(tocc_env.env("paper", **SHORT), num_cycles=20)


def test_family_env_resamples_worlds():
    env = tocc_env.parallel_env(scenarios.RandomizedFamily(n_robots=3), horizon=0.5)
    parallel_api_test(env, num_cycles=60)
    env.reset(seed=1)
    first = env.scenario
    env.reset()
    assert env.scenario != first and env.scenario.n_robots == 3


def test_gymnasium_env_checker():
    env = gymnasium.make("tocc_env/Coverage-v0", scenario="paper", **SHORT)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, env.unwrapped.sim.layout.size) and obs.dtype == np.float32
    assert env.action_space.shape == (4, 2)
    obs, r, term, _, info = env.step(env.action_space.sample())
    assert r == pytest.approx(-info["time_cost"] / 1e4) and not term


def test_make_with_module_prefix_and_make_vec():
    env = gymnasium.make("tocc_env:tocc_env/Coverage-v0", scenario="paper", **SHORT)
    env.reset(seed=0)
    venv = gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=2, scenario="paper", **SHORT)
    obs, _ = venv.reset(seed=0)
    assert obs.shape[0] == 2
    obs, r, *_ = venv.step(venv.action_space.sample())
    assert r.shape == (2,)
    venv.close()


def _rollout(seed, scenario="paper", **kw):
    """A whole episode (to truncation) under seeded random actions."""
    env = tocc_env.parallel_env(scenario, horizon=2.0, **kw)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [np.stack([obs[a] for a in env.agents])]
    rewards = []
    while env.agents:
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        obs, rew, *_ = env.step(actions)
        trace.append(np.stack([obs[a] for a in env.possible_agents]))
        rewards.append([rew[a] for a in env.possible_agents])
    assert len(rewards) == env.scenario.max_steps
    return np.stack(trace), np.array(rewards), env.positions


@pytest.mark.parametrize("scenario", ["paper", scenarios.randomized(5),
                                      scenarios.RandomizedFamily(n_robots=3)])
@pytest.mark.parametrize("reward", ["team", "marginal"])
def test_whole_episode_determinism(scenario, reward):
    a_obs, a_rew, a_pos = _rollout(3, scenario=scenario, reward=reward)
    b_obs, b_rew, b_pos = _rollout(3, scenario=scenario, reward=reward)
    assert a_obs.tobytes() == b_obs.tobytes() and a_rew.tobytes() == b_rew.tobytes()
    assert a_pos.tobytes() == b_pos.tobytes()
    c_obs, _, _ = _rollout(4, scenario=scenario, reward=reward)
    assert not np.array_equal(a_obs, c_obs)


def test_truncation_at_horizon_and_step_after_end():
    env = tocc_env.parallel_env("paper", horizon=0.05)
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    for k in range(5):
        _, _, term, trunc, _ = env.step(zero)
        assert not any(term.values())
        assert all(trunc.values()) == (k == 4)
    assert env.agents == [] and env.time == pytest.approx(0.05)
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(zero)


def test_observation_space_is_the_same_object_and_spaces_are_float32():
    env = tocc_env.parallel_env("paper")
    assert env.observation_space("robot_1") is env.observation_space("robot_1")
    assert env.action_space("robot_0").dtype == np.float32
    assert env.observation_space("robot_0").dtype == np.float32
    env.reset(seed=0)
    assert env.state().shape == env.state_space.shape and env.state().dtype == np.float32


def test_infos_and_public_state():
    env = tocc_env.parallel_env("paper")
    obs, infos = env.reset(seed=1)
    st = tocc_env.metrics.cells(env.scenario, env.positions, env.time)
    info = infos["robot_2"]
    assert info["mass"] == pytest.approx(st.mass[2])
    assert info["centroid"] == pytest.approx(st.centroid[2])
    assert info["time_cost"] == pytest.approx(st.time_cost)
    assert info["rms_response_time"] == pytest.approx(np.sqrt(st.time_cost / st.mass.sum()))
    decoded = env.layout.unpack(obs["robot_2"], side=100.0, speeds=env.scenario.speeds_array,
                                horizon=60.0)
    assert decoded["speed"] == pytest.approx(12.0)
    assert decoded["position"] == pytest.approx(env.positions[2], abs=1e-4)
    assert decoded["centroid"] == pytest.approx(st.centroid[2], abs=1e-4)


def test_rewards_team_marginal_cell():
    sc = scenarios.paper()
    for reward in ("team", "marginal", "cell"):
        env = tocc_env.parallel_env(sc, reward=reward, reward_scale=1.0)
        env.reset(seed=2)
        _, rew, *_ = env.step({a: np.zeros(2) for a in env.agents})
        st = tocc_env.metrics.cells(sc, env.positions, env.time)
        if reward == "team":
            assert all(r == pytest.approx(-st.time_cost) for r in rew.values())
        elif reward == "cell":
            assert [rew[a] for a in env.agents] == pytest.approx(-st.cost)
        else:
            for i, a in enumerate(env.agents):
                others = [j for j in range(4) if j != i]
                without = tocc_env.metrics.time_cost(
                    sc.replace(speeds=[sc.speeds[j] for j in others]), env.positions[others],
                    env.time)
                assert rew[a] == pytest.approx(without - st.time_cost, rel=1e-9)


def test_dynamics_exact_zero_order_hold_and_saturation():
    sc = scenarios.paper(initial_positions=[(50, 50), (20, 20), (80, 20), (20, 80)])
    env = tocc_env.parallel_env(sc)
    env.reset(seed=0)
    act = {"robot_0": np.array([1.0, 1.0]), "robot_1": np.array([0.5, 0.0]),
           "robot_2": np.zeros(2), "robot_3": np.array([0.0, -0.25])}
    env.step(act)
    d = sc.disturbance_displacement(0.0, 0.01)
    p = env.positions
    assert p[0] == pytest.approx(np.array([50, 50]) + 8.0 * 0.01 * np.array([1, 1]) / np.sqrt(2) + d)
    assert p[1] == pytest.approx(np.array([20, 20]) + [0.05, 0.0] + d)
    assert p[3] == pytest.approx(np.array([20, 80]) + [0.0, -9 * 0.25 * 0.01] + d)
    # robots are kept inside Q
    env = tocc_env.parallel_env(sc.replace(initial_positions=[(0.01, 99.99)] * 4))
    env.reset(seed=0)
    env.step({a: np.array([-1.0, 1.0]) for a in env.agents})
    assert ((env.positions >= 0) & (env.positions <= 100)).all()


def test_unsaturated_scenario_has_unbounded_actions():
    env = tocc_env.parallel_env("paper", saturate=False)
    assert np.isinf(env.action_space("robot_0").high).all()
    env.reset(seed=0)
    before = env.positions
    env.step({a: np.array([30.0, 0.0]) for a in env.agents})
    assert env.positions[0, 0] - before[0, 0] == pytest.approx(30 * 8 * 0.01 - (np.cos(0.01) - 1) * 0,
                                                              abs=0.02)
    # Unbounded is not infinite: inf is refused as in a bounded space.
    with pytest.raises(ValueError, match="robot_2.*NaN or inf"):
        env.step({a: np.array([np.inf if a == "robot_2" else 0.0, 0.0]) for a in env.agents})


@pytest.mark.parametrize("bad, err, match", [
    ({"robot_0": [np.nan, 0]}, ValueError, "robot_0.*NaN"),
    ({"robot_1": [np.inf, 0]}, ValueError, "robot_1.*NaN or inf"),
    ({"robot_2": [0, 0, 0]}, ValueError, "robot_2 must have shape \\(2,\\)"),
    ({"robot_3": [2.0, 0]}, ValueError, "robot_3.*outside the action space"),
    ({"robot_3": "up"}, TypeError, "robot_3"),
])
def test_bad_actions(bad, err, match):
    env = tocc_env.parallel_env("paper")
    env.reset(seed=0)
    actions = {a: np.zeros(2) for a in env.agents}
    actions.update(bad)
    with pytest.raises(err, match=match):
        env.step(actions)


def test_unknown_and_missing_agents_and_step_before_reset():
    env = tocc_env.parallel_env("paper")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({a: np.zeros(2) for a in env.possible_agents})
    env.reset(seed=0)
    actions = {a: np.zeros(2) for a in env.agents}
    with pytest.raises(ValueError, match="unknown agent key 'robot_9'"):
        env.step({**actions, "robot_9": np.zeros(2)})
    del actions["robot_1"]
    with pytest.raises(ValueError, match="missing actions for agents \\['robot_1'\\]"):
        env.step(actions)
    with pytest.raises(ValueError, match="unknown agent 'robot_7'"):
        env.observation_space("robot_7")


def test_gym_bad_actions():
    env = tocc_env.CoverageEnv("paper")
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros((4, 2)))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape \\(4, 2\\)"):
        env.step(np.zeros((3, 2)))
    bad = np.zeros((4, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="robot_2.*NaN"):
        env.step(bad)


def test_bad_env_options():
    with pytest.raises(ValueError, match="unknown reward 'own'"):
        tocc_env.parallel_env("paper", reward="own")
    with pytest.raises(ValueError, match="unknown scenario key 'horizn'"):
        tocc_env.parallel_env("paper", horizn=3)
    with pytest.raises(ValueError, match="unknown scenario preset key .papr..*did you mean 'paper'"):
        tocc_env.parallel_env("papr")
    with pytest.raises(ValueError, match="render_mode"):
        tocc_env.parallel_env("paper", render_mode="ascii")
    with pytest.raises(ValueError, match="marginal.*at least 2 robots"):
        tocc_env.parallel_env("paper", speeds=[5.0], reward="marginal")


@pytest.mark.parametrize("mode", ["rgb_array"])
def test_render_modes(mode):
    env = tocc_env.parallel_env("paper", render_mode=mode)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    genv = gymnasium.make("tocc_env/Coverage-v0", render_mode=mode)
    genv.reset(seed=0)
    assert genv.render().shape == frame.shape


def test_pickling_round_trip():
    env = tocc_env.parallel_env("paper")
    env.reset(seed=0)
    clone = pickle.loads(pickle.dumps(env))
    a = {ag: np.array([0.3, -0.2]) for ag in env.agents}
    o1, *_ = env.step(a)
    o2, *_ = clone.step(a)
    assert all(np.array_equal(o1[k], o2[k]) for k in o1)

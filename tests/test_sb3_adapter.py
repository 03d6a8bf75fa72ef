"""RobotVecEnv against the ParallelEnv stepped by hand, VecEnv sanity, seeded PPO determinism."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from agents.sb3_adapter import RobotVecEnv
from tocc_env import RandomizedFamily, TOCCParallelEnv
from tocc_env.scenarios import paper
from tocc_env.vector_env import BatchedCoverageSim, CoverageSimLoop

SHORT = {"frame_skip": 10, "horizon": 1.0, "resolution": 40}   # 10 steps per episode


def _scenarios():
    # Batched, and on per-copy sims where the batch cannot run (accidents).
    return [pytest.param(paper(**SHORT), {}, BatchedCoverageSim, id="paper"),
            pytest.param(RandomizedFamily(3, SHORT), {}, BatchedCoverageSim, id="family"),
            pytest.param(paper(**SHORT), {"risk_patch": 3}, BatchedCoverageSim,
                         id="paper-risk-patch"),
            pytest.param(paper(accident_rate=2.0, **SHORT), {}, CoverageSimLoop,
                         id="paper-accidents")]


@pytest.mark.parametrize("scenario, options, sim", _scenarios())
def test_matches_parallel_env_by_hand(scenario, options, sim):
    copies, seed, steps = 2, 7, 25   # crosses two auto-resets
    venv = RobotVecEnv(scenario, copies, **options)
    assert isinstance(venv.sim, sim)
    n = venv.n_robots
    envs = [TOCCParallelEnv(scenario, **options) for _ in range(copies)]
    venv.seed(seed)
    got = venv.reset()
    want = [env.reset(seed=seed + b * n)[0] for b, env in enumerate(envs)]
    agents = envs[0].possible_agents
    np.testing.assert_array_equal(got, np.concatenate([[w[a] for a in agents] for w in want]))
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-0.7, 0.7, size=(copies * n, 2)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        for b, env in enumerate(envs):
            rows = slice(b * n, (b + 1) * n)
            o, r, term, trunc, _ = env.step({a: actions[b * n + i] for i, a in enumerate(agents)})
            np.testing.assert_array_equal(rewards[rows], np.array([r[a] for a in agents],
                                                                  dtype=np.float32))
            assert not any(term.values())
            assert list(dones[rows]) == [trunc[a] for a in agents]
            last = np.stack([o[a] for a in agents])
            if trunc[agents[0]]:
                for i in range(n):
                    info = infos[b * n + i]
                    assert info["TimeLimit.truncated"] is True
                    np.testing.assert_array_equal(info["terminal_observation"], last[i])
                    assert info["episode"]["l"] == env.scenario.max_steps
                o, _ = env.reset()
                last = np.stack([o[a] for a in agents])
            else:
                assert all(infos[b * n + i] == {} for i in range(n))
            np.testing.assert_array_equal(obs[rows], last)


def test_vecenv_sanity():
    venv = RobotVecEnv(paper(**SHORT), 2)
    assert venv.num_envs == 2 * 4
    venv.seed(3)
    obs = venv.reset()
    assert obs.dtype == np.float32 and obs.shape == (8,) + venv.observation_space.shape
    for _ in range(12):
        actions = np.stack([venv.action_space.sample() for _ in range(venv.num_envs)])
        obs, rewards, dones, infos = venv.step(actions)
        assert obs.dtype == np.float32 and obs.shape == (8,) + venv.observation_space.shape
        assert rewards.dtype == np.float32 and rewards.shape == (8,)
        assert dones.dtype == bool and isinstance(infos, list) and len(infos) == 8
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
    assert venv.get_attr("render_mode") == [None] * 8
    assert venv.env_is_wrapped(VecNormalize) == [False] * 8
    assert venv.get_attr("n", indices=[0, 5]) == [4, 4]
    assert venv.get_attr("scenario", indices=[3]) == [venv.scenarios[0]]
    assert venv.get_attr("time_cost", indices=[4]) == [venv.sim.time_cost[1]]
    np.testing.assert_array_equal(venv.env_method("state", indices=[6])[0],
                                  venv.sim.world(1).state())
    with pytest.raises(AttributeError, match="read-only"):
        venv.set_attr("reward_scale", 1.0)
    with pytest.raises(ValueError, match=r"\['5 \(copy 1 robot_1\)'\] contain NaN"):
        bad = np.zeros((8, 2))
        bad[5, 0] = np.nan
        venv.step(bad)
    with pytest.raises(ValueError, match="NaN"):
        venv.step(np.full((8, 2), np.nan))


def test_seeds_repeat_and_differ():
    def first_obs(seed):
        venv = RobotVecEnv("randomized", 2, n_robots=3, **SHORT)
        venv.seed(seed)
        return venv.reset()
    np.testing.assert_array_equal(first_obs(5), first_obs(5))
    assert not np.array_equal(first_obs(5), first_obs(6))


def _train(seed: int) -> list[np.ndarray]:
    venv = VecNormalize(RobotVecEnv("randomized", 2, n_robots=3, **SHORT), gamma=0.95)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=128, n_epochs=2, gamma=0.95, seed=seed,
                device="cpu", policy_kwargs={"net_arch": [16, 16]})
    model.learn(2 * 64 * 6 * 3)
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


@pytest.fixture
def one_thread():
    # Tiny networks train faster on one thread, and the machine is shared.
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_seeded_ppo_is_bit_identical(one_thread):
    a, b, c = _train(11), _train(11), _train(12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))

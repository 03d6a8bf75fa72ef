"""TorchRL (the optional ``torchrl`` extra): ``PettingZooWrapper`` around the ParallelEnv, and the
natively batched ``CoverageTorchEnv`` against B ParallelEnvs stepped by hand, bit for bit."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

torchrl = pytest.importorskip("torchrl")
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.envs import step_mdp
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType, check_env_specs

import tocc_env
from tocc_env import RandomizedFamily
from tocc_env.torchrl import INFO_KEYS, CoverageTorchEnv
from tocc_env.vector_env import BatchedCoverageSim, CoverageSimLoop

SHORT = {"frame_skip": 10, "horizon": 1.0, "resolution": 40}   # 10 steps per episode
# (scenario, ParallelEnv options): the paper preset, the randomized family and the options.
CASES = {
    "paper": ("paper", SHORT),
    "family": (RandomizedFamily(3, SHORT), {}),
    "marginal": ("paper", {"reward": "marginal", **SHORT}),
    "risk-patch": ("paper", {"risk_patch": 3, **SHORT}),
    "accidents": ("paper", {"accident_rate": 2.0, **SHORT}),
}


def _wrapper(scenario, options) -> PettingZooWrapper:
    return PettingZooWrapper(tocc_env.parallel_env(scenario, **options), use_mask=False,
                             categorical_actions=False, return_state=True, seed=0,
                             group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)


@pytest.mark.parametrize("case", list(CASES))
def test_pettingzoo_wrapper_constructs_checks_and_rolls_out(case):
    scenario, options = CASES[case]
    env = _wrapper(scenario, options)
    assert list(env.group_map) == ["agents"]
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)   # through a truncation and a reset
    assert td.batch_size == (12,)
    assert td["next", "done"].squeeze(-1).tolist() == [False] * 9 + [True] + [False] * 2
    assert torch.isfinite(td["next", "agents", "reward"]).all()


@pytest.mark.parametrize("case", list(CASES))
def test_native_env_passes_check_env_specs(case):
    scenario, options = CASES[case]
    env = CoverageTorchEnv(scenario, num_envs=3, seed=0, **options)
    loop = options.get("accident_rate", 0) > 0
    assert isinstance(env.sim, CoverageSimLoop if loop else BatchedCoverageSim)
    check_env_specs(env)
    assert env.batch_size == (3,)
    n, d = env.n_agents, env.layout.size
    assert env.full_observation_spec["agents", "observation"].shape == (3, n, d)
    assert env.full_observation_spec["state"].shape == (3, 7 * n + 1)
    assert env.full_reward_spec["agents", "reward"].shape == (3, n, 1)
    for key in ("done", "terminated", "truncated"):
        assert env.full_done_spec["agents", key].shape == (3, n, 1)
        assert env.full_done_spec[key].shape == (3, 1)
    action = env.full_action_spec["agents", "action"]
    assert isinstance(action, Bounded) and action.shape == (3, n, 2)
    ref = tocc_env.parallel_env(scenario, **options).action_space("robot_0")
    assert (action.space.low == float(ref.low[0])).all()
    assert (action.space.high == float(ref.high[0])).all()


def _policy(actions: np.ndarray):
    """A TorchRL policy that plays ``actions`` (T, B, N, 2), one row per call."""
    step = iter(range(len(actions)))

    def act(td: TensorDict) -> TensorDict:
        td.set(("agents", "action"), torch.from_numpy(actions[next(step)]))
        return td
    return act


def _stack(per_agent: dict, names: list[str]) -> np.ndarray:
    return np.stack([np.asarray(per_agent[a]) for a in names])


def _infos(infos: dict, names: list[str]) -> dict[str, np.ndarray]:
    return {k: np.array([infos[a][k] for a in names], dtype=np.float32) for k in INFO_KEYS}


class _HandStepped:
    """B ParallelEnvs, env b reset with seed ``seed + b``, then on at every truncation."""

    def __init__(self, scenario, options, seed: int, count: int):
        self.envs = [tocc_env.parallel_env(scenario, **options) for _ in range(count)]
        self.names = self.envs[0].possible_agents
        self.obs = [e.reset(seed=seed + b)[0] for b, e in enumerate(self.envs)]

    def observations(self) -> np.ndarray:
        return np.stack([_stack(o, self.names) for o in self.obs])

    def step(self, actions: np.ndarray) -> list[tuple]:
        out = []
        for b, env in enumerate(self.envs):
            obs, rew, _, trunc, infos = env.step(dict(zip(self.names, actions[b])))
            out.append((_stack(obs, self.names), _stack(rew, self.names), trunc[self.names[0]],
                        env.state(), _infos(infos, self.names)))
            self.obs[b] = obs
        return out

    def reset(self, b: int) -> None:
        self.obs[b] = self.envs[b].reset()[0]


@pytest.mark.parametrize("case", list(CASES))
def test_native_rollout_is_bit_identical_to_parallel_envs_stepped_by_hand(case):
    scenario, options = CASES[case]
    count, steps = 3, 23   # two truncations, each followed by TorchRL's reset
    env = CoverageTorchEnv(scenario, num_envs=count, seed=7, **options)
    actions = np.random.default_rng(1).uniform(-1, 1, (steps, count, env.n_agents, 2))
    actions = actions.astype(np.float32)
    td = env.rollout(steps, policy=_policy(actions), break_when_any_done=False)
    ref = _HandStepped(scenario, options, 7, count)
    for t in range(steps):
        np.testing.assert_array_equal(td["agents", "observation"][:, t].numpy(),
                                      ref.observations(), err_msg=f"obs before step {t}")
        nxt = td["next"][:, t]
        for b, (obs, rew, trunc, state, infos) in enumerate(ref.step(actions[t])):
            np.testing.assert_array_equal(nxt["agents", "observation"][b].numpy(), obs)
            np.testing.assert_array_equal(nxt["agents", "reward"][b, :, 0].numpy(),
                                          rew.astype(np.float32))
            assert nxt["done"][b].item() is nxt["truncated"][b].item() is trunc
            assert nxt["agents", "truncated"][b].all().item() is trunc
            assert not nxt["terminated"][b].item()
            np.testing.assert_array_equal(nxt["state"][b].numpy(), state)
            for key in INFO_KEYS:
                np.testing.assert_array_equal(nxt["agents", "info", key][b].numpy(),
                                              infos[key], err_msg=key)
            if trunc:
                ref.reset(b)
    if case == "accidents":
        assert td["next", "agents", "info", "accident_id"].max() >= 0   # some robot dispatched


@pytest.mark.parametrize("case", ["paper", "family"])
def test_partial_reset_resets_only_the_masked_worlds(case):
    scenario, options = CASES[case]
    count = 4
    env = CoverageTorchEnv(scenario, num_envs=count, seed=3, **options)
    ref = _HandStepped(scenario, options, 3, count)
    rng = np.random.default_rng(2)
    td = env.reset()
    for k in range(8):
        a = rng.uniform(-1, 1, (count, env.n_agents, 2)).astype(np.float32)
        td["agents", "action"] = torch.from_numpy(a)
        td = step_mdp(env.step(td))
        ref.step(a)
        if k == 2:   # worlds 0 and 2 start over, the others run on: the worlds now differ in time
            mask = torch.tensor([[True], [False], [True], [False]])
            before = td["agents", "observation"].clone()
            td.set("_reset", mask)
            td = env.reset(td)
            ref.reset(0)
            ref.reset(2)
            np.testing.assert_array_equal(td["agents", "observation"][[1, 3]].numpy(),
                                          before[[1, 3]].numpy())
            assert not (td["agents", "observation"][[0, 2]] == before[[0, 2]]).all()
        np.testing.assert_array_equal(td["agents", "observation"].numpy(), ref.observations())
    np.testing.assert_array_equal(env.sim.world(1).steps, 8)
    np.testing.assert_array_equal(env.sim.world(0).steps, 5)


def test_group_reset_key_works_like_the_root_one():
    env = CoverageTorchEnv("paper", num_envs=2, seed=0, **SHORT)
    td = env.reset()
    td["agents", "action"] = torch.zeros(2, 4, 2)
    td = step_mdp(env.step(td))
    before = td["agents", "observation"].clone()
    td.set(("agents", "_reset"), torch.tensor([[[False]] * 4, [[True]] * 4]))
    td = env.reset(td)
    assert (td["agents", "observation"][0] == before[0]).all()
    assert not (td["agents", "observation"][1] == before[1]).all()


def _rollout(env: CoverageTorchEnv, steps: int = 13) -> TensorDict:
    actions = np.full((steps, env.num_envs, env.n_agents, 2), 0.3, dtype=np.float32)
    return env.rollout(steps, policy=_policy(actions), break_when_any_done=False)


def test_seeding_is_deterministic_and_follows_torchrl():
    family = RandomizedFamily(3, SHORT)
    first = _rollout(CoverageTorchEnv(family, num_envs=2, seed=11))
    assert (first == _rollout(CoverageTorchEnv(family, num_envs=2, seed=11))).all()
    assert not (first == _rollout(CoverageTorchEnv(family, num_envs=2, seed=12))).all()
    env = CoverageTorchEnv(family, num_envs=2)   # unseeded: from entropy
    _rollout(env)
    nxt = env.set_seed(11)   # takes effect at the next reset, which rollout() makes
    assert isinstance(nxt, int) and nxt != 11   # TorchRL's next seed for another env
    assert (_rollout(env) == first).all()
    # World b is seeded s + b: world 1 of seed 11 is world 0 of seed 12.
    shifted = _rollout(CoverageTorchEnv(family, num_envs=1, seed=12))
    assert (first[1] == shifted[0]).all()
    with pytest.raises(ValueError, match="seed"):
        env.set_seed(-1)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="num_envs"):
        CoverageTorchEnv("paper", num_envs=0)
    with pytest.raises(ValueError, match="num_envs"):
        CoverageTorchEnv("paper", num_envs=-2)
    with pytest.raises(TypeError, match="num_envs"):
        CoverageTorchEnv("paper", num_envs=2.0)
    with pytest.raises(ValueError, match="reward"):
        CoverageTorchEnv("paper", num_envs=2, reward="selfish")
    with pytest.raises(TypeError, match="scenario"):
        CoverageTorchEnv(42, num_envs=2)
    env = CoverageTorchEnv("paper", num_envs=2, seed=0, **SHORT)
    td = env.reset()
    td["agents", "action"] = torch.zeros(2, 4, 3)
    with pytest.raises(ValueError, match=r"shape \(2, 4, 2\)"):
        env.step(td)
    bad = torch.zeros(2, 4, 2)
    bad[1, 2, 0] = float("nan")
    td["agents", "action"] = bad
    with pytest.raises(ValueError, match=r"env 1 robot_2.\] contains NaN"):
        env.step(td)
    bad[1, 2, 0] = 1.5
    with pytest.raises(ValueError, match=r"env 1 robot_2.*outside the action space"):
        env.step(td)
    with pytest.raises(TypeError, match="unknown arguments"):
        env.reset(positions=None)


def test_unsaturated_scenario_has_an_unbounded_action_spec():
    env = CoverageTorchEnv("paper", num_envs=2, seed=0, saturate=False, **SHORT)
    assert isinstance(env.full_action_spec["agents", "action"], Unbounded)
    td = env.reset()
    td["agents", "action"] = torch.full((2, 4, 2), 5.0)
    assert torch.isfinite(env.step(td)["next", "agents", "observation"]).all()


def test_import_tocc_env_does_not_import_the_extra():
    code = "import sys, tocc_env; assert 'torchrl' not in sys.modules, 'torchrl imported'"
    subprocess.run([sys.executable, "-c", code], check=True)

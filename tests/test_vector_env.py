"""The batched core and CoverageVectorEnv against the per-world reference, bit for bit."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import tocc_env
from tocc_env import ObservationLayout, RandomizedFamily, vector_env
from tocc_env.scenarios import paper
from tocc_env.simulation import CoverageSim
from tocc_env.vector_env import (
    BatchedCoverageSim,
    CoverageSimLoop,
    CoverageVectorEnv,
    coverage_worlds,
)

SHORT = {"frame_skip": 10, "horizon": 1.0, "resolution": 40}   # 10 steps per episode
ID = "tocc_env/Coverage-v0"


def _rngs(seed: int, count: int) -> list[np.random.Generator]:
    return [np.random.default_rng(seed + b) for b in range(count)]


def _assert_same_state(got: BatchedCoverageSim, want: CoverageSimLoop) -> None:
    np.testing.assert_array_equal(got.obs, want.obs)
    for name in ("time_cost", "rms_response_time", "mass", "centroid", "cost"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert got.scenarios == want.scenarios


@pytest.mark.parametrize("scenario", [
    paper(**SHORT),
    paper(speeds=[8.0, 10.0, 12.0, 9.0, 7.0, 11.0, 6.5, 13.0, 9.5, 10.5], **SHORT),
    RandomizedFamily(3, SHORT),
], ids=["paper", "paper-10-robots", "family"])
@pytest.mark.parametrize("reward, patch", [("team", 0), ("marginal", 0), ("cell", 0),
                                           ("team", 5)])
def test_batch_matches_the_loop_through_resets(scenario, reward, patch, monkeypatch):
    # Chunks of 3 worlds: a batch of 7 also crosses partition_batch calls.
    monkeypatch.setattr(vector_env, "_CHUNK_BYTES", 3 * 8 * 40 * 40)
    count = 7
    got = BatchedCoverageSim(scenario, count, reward=reward, risk_patch=patch)
    want = CoverageSimLoop(scenario, count, reward=reward, risk_patch=patch)
    assert got._chunk == 3
    got_rngs, want_rngs = _rngs(3, count), _rngs(3, count)
    got.reset(got_rngs)
    want.reset(want_rngs)
    _assert_same_state(got, want)
    rng = np.random.default_rng(0)
    for k in range(27):   # two truncations of every world, and partial resets in between
        actions = rng.uniform(-1.3, 1.3, size=(count, got.n, 2))
        obs, rewards, truncated = got.step(actions)
        obs_w, rewards_w, truncated_w = want.step(actions)
        np.testing.assert_array_equal(obs, obs_w)
        np.testing.assert_array_equal(rewards, rewards_w)
        np.testing.assert_array_equal(truncated, truncated_w)
        mask = truncated.copy()
        if k == 4:   # reset some worlds early: the worlds are then at different times
            mask[[1, 4, 5]] = True
        if mask.any():
            got.reset(got_rngs, mask)
            want.reset(want_rngs, mask)
        _assert_same_state(got, want)
    np.testing.assert_array_equal(got.steps, [w.steps for w in want.sims])


def test_world_snapshot_is_the_per_world_sim():
    scenario = RandomizedFamily(4, SHORT)
    got, want = BatchedCoverageSim(scenario, 3), CoverageSimLoop(scenario, 3)
    got.reset(_rngs(8, 3))
    want.reset(_rngs(8, 3))
    for _ in range(4):
        actions = np.full((3, 4, 2), 0.4)
        got.step(actions)
        want.step(actions)
    for b in range(3):
        snap, live = got.world(b), want.world(b)
        np.testing.assert_array_equal(snap.observations(), live.observations())
        np.testing.assert_array_equal(snap.stats.labels, live.stats.labels)
        np.testing.assert_array_equal(snap.state(), live.state())
        np.testing.assert_array_equal(snap.frame(64), live.frame(64))
        snap.step(np.zeros((4, 2)))   # a copy: the batch does not move
    np.testing.assert_array_equal(got.obs, want.obs)


def test_family_draws_a_world_per_env_and_per_episode():
    sim = BatchedCoverageSim(RandomizedFamily(3, SHORT), 4)
    rngs = _rngs(0, 4)
    sim.reset(rngs)
    first = list(sim.scenarios)
    assert len({repr(sc) for sc in first}) == 4 and all(sc.n_robots == 3 for sc in first)
    np.testing.assert_array_equal(sim.speeds, [sc.speeds for sc in first])
    mask = np.array([False, True, False, True])
    sim.reset(rngs, mask)
    assert [sc is old for sc, old in zip(sim.scenarios, first)] == [True, False, True, False]


def test_batch_refuses_what_only_the_loop_runs():
    with pytest.raises(ValueError, match="accident_rate > 0.*CoverageSimLoop"):
        BatchedCoverageSim(paper(accident_rate=0.1, **SHORT), 2)
    assert isinstance(coverage_worlds(paper(accident_rate=0.1, **SHORT), 2), CoverageSimLoop)
    assert isinstance(coverage_worlds(paper(**SHORT), 2, risk_patch=3), BatchedCoverageSim)
    assert isinstance(coverage_worlds(RandomizedFamily(3, SHORT), 2), BatchedCoverageSim)
    assert isinstance(coverage_worlds(paper(**SHORT), 1), CoverageSimLoop)
    with pytest.raises(TypeError, match="scenario must be"):
        coverage_worlds("paper", 2)
    with pytest.raises(ValueError, match="build_batch\\(\\) with risk_patch > 0 needs patches="):
        ObservationLayout(patch=3).build_batch(
            positions=np.zeros((1, 2, 2)), speeds=np.ones((1, 2)), side=1.0, horizon=1.0,
            time=np.zeros(1), centroids=np.zeros((1, 2, 2)), prev_centroids=np.zeros((1, 2, 2)),
            period=0.1, mass=np.ones((1, 2)), cost=np.ones((1, 2)),
            adjacency=np.zeros((1, 2, 2), dtype=bool), dispatched=np.zeros((1, 2), dtype=bool))
    with pytest.raises(ValueError, match="restore\\(\\) needs a fixed scenario"):
        CoverageSim(RandomizedFamily(3, SHORT)).restore(np.zeros((3, 2)), 1, np.zeros((3, 2)),
                                                          np.zeros((3, 2)))
    sim = BatchedCoverageSim(paper(**SHORT), 2)
    with pytest.raises(RuntimeError, match=r"worlds \[0, 1\] were never reset"):
        sim.step(np.zeros((2, 4, 2)))
    sim.reset(_rngs(0, 2))
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 4, 2\)"):
        sim.step(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="mask must be a bool array of shape \\(2,\\)"):
        sim.reset(_rngs(0, 2), np.array([1, 0]))


# ---- CoverageVectorEnv ---------------------------------------------------------------------------
def _pair(count: int, mode: AutoresetMode, **kwargs):
    ours = gymnasium.make_vec(ID, num_envs=count, vectorization_mode="vector_entry_point",
                              autoreset_mode=mode, **kwargs)
    sync = gymnasium.make_vec(ID, num_envs=count, vectorization_mode="sync",
                              vector_kwargs={"autoreset_mode": mode}, **kwargs)
    return ours, sync


def _assert_same_infos(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for key, value in got.items():
        if key.startswith("_"):
            np.testing.assert_array_equal(value, want[key], err_msg=key)
        elif key == "final_info":
            _assert_same_infos(value, want[key])
        else:
            mask = got[f"_{key}"]
            if value.dtype == object:
                for a, b in zip(value[mask], want[key][mask]):
                    np.testing.assert_array_equal(a, b)
            else:
                assert value.dtype == want[key].dtype, key
                np.testing.assert_array_equal(value[mask], want[key][mask], err_msg=key)


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.value)
@pytest.mark.parametrize("scenario", ["paper", RandomizedFamily(3)], ids=["paper", "family"])
def test_vector_env_matches_sync_vector_env(mode, scenario):
    count = 3
    ours, sync = _pair(count, mode, scenario=scenario, **SHORT)
    assert isinstance(ours.unwrapped, CoverageVectorEnv)
    assert ours.metadata["autoreset_mode"] is mode
    assert ours.single_action_space == sync.single_action_space
    assert ours.observation_space == sync.observation_space
    got, want = ours.reset(seed=5), sync.reset(seed=5)
    np.testing.assert_array_equal(got[0], want[0])
    _assert_same_infos(got[1], want[1])
    rng = np.random.default_rng(1)
    ended = np.zeros(count, dtype=bool)
    for k in range(24):   # crosses two horizons, plus a partial reset
        if k == 13:
            mask = np.array([True, False, True])
            got = ours.reset(seed=[40, None, 42], options={"reset_mask": mask})
            want = sync.reset(seed=[40, None, 42], options={"reset_mask": mask})
            np.testing.assert_array_equal(got[0], want[0])
            _assert_same_infos(got[1], want[1])
        actions = rng.uniform(-1, 1, size=ours.action_space.shape).astype(np.float32)
        if mode is AutoresetMode.DISABLED and ended.any():
            with pytest.raises(RuntimeError, match="reached the horizon.*reset_mask"):
                ours.step(actions)
            got = ours.reset(options={"reset_mask": ended})
            want = sync.reset(options={"reset_mask": ended})
            np.testing.assert_array_equal(got[0], want[0])
        got, want = ours.step(actions), sync.step(actions)
        ended = got[3]
        for a, b, name in zip(got[:4], want[:4], ("obs", "reward", "terminated", "truncated")):
            assert a.dtype == b.dtype, name
            np.testing.assert_array_equal(a, b, err_msg=f"{name} at step {k}")
        _assert_same_infos(got[4], want[4])
    ours.close()
    sync.close()


def test_make_vec_defaults_to_the_vector_entry_point_and_renders():
    envs = gymnasium.make_vec(ID, num_envs=2, scenario="paper", render_mode="rgb_array", **SHORT)
    assert isinstance(envs.unwrapped, CoverageVectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    envs.reset(seed=0)
    single = tocc_env.CoverageEnv("paper", render_mode="rgb_array", **SHORT)
    single.reset(seed=1)
    frames = envs.render()
    assert len(frames) == 2
    np.testing.assert_array_equal(frames[1], single.render())


def test_vector_env_bad_actions_name_the_env_and_robot():
    envs = CoverageVectorEnv(3, "paper", **SHORT)
    with pytest.raises(RuntimeError, match="before reset"):
        envs.step(np.zeros((3, 4, 2)))
    envs.reset(seed=0)
    bad = np.zeros((3, 4, 2))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"\['env 1 robot_2'\] contains NaN"):
        envs.step(bad)
    bad[1, 2, 0] = 0.0
    bad[2, 3] = [1.5, 0.0]
    with pytest.raises(ValueError, match=r"\['env 2 robot_3'\].*outside the action space"):
        envs.step(bad)
    with pytest.raises(ValueError, match=r"must have shape \(3, 4, 2\), got shape \(4, 2\)"):
        envs.step(np.zeros((4, 2)))
    for _ in range(10):
        envs.step(np.zeros((3, 4, 2)))
    bad[:] = 0.0
    bad[0, 0] = np.nan   # env 0 restarts at this step: its action is ignored, as in SyncVectorEnv
    envs.step(bad)


def test_vector_env_options_and_errors():
    envs = CoverageVectorEnv(2, "paper", **SHORT)
    start = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0], [40.0, 40.0]])
    envs.reset(seed=0, options={"positions": start})
    np.testing.assert_array_equal(envs.sim.positions, [start, start])
    blocks = np.stack([start, start[::-1]])
    envs.reset(options={"positions": blocks})
    np.testing.assert_array_equal(envs.sim.positions, blocks)
    with pytest.warns(UserWarning, match="ignoring unknown reset options \\['speed'\\]"):
        envs.reset(options={"speed": 3})
    with pytest.raises(ValueError, match=r"positions'\]\[1\] \(env 1\).*outside Q"):
        envs.reset(options={"positions": np.stack([start, start + 90.0])})
    with pytest.raises(ValueError, match="selects no env"):
        envs.reset(options={"reset_mask": np.zeros(2, dtype=bool)})
    with pytest.raises(ValueError, match="one entry per env \\(2\\)"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="unknown autoreset_mode 'later'"):
        CoverageVectorEnv(2, autoreset_mode="later")
    with pytest.raises(ValueError, match="render_mode"):
        CoverageVectorEnv(2, render_mode="human")


def test_vector_env_with_accidents_runs_per_world_and_matches_sync():
    ours, sync = _pair(2, AutoresetMode.NEXT_STEP, scenario="paper", accident_rate=2.0, **SHORT)
    assert isinstance(ours.unwrapped.sim, CoverageSimLoop)
    ours.reset(seed=3)
    sync.reset(seed=3)
    for _ in range(12):
        actions = np.full((2, 4, 2), 0.2, dtype=np.float32)
        got, want = ours.step(actions), sync.step(actions)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        _assert_same_infos(got[4], want[4])

"""CoverageSim's step: the fused compiled refresh agrees with its pieces, bit for bit."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from tocc_env import scenarios
from tocc_env.dynamics import advance
from tocc_env.partition import _core_serial, partition
from tocc_env.simulation import CoverageSim, coverage_summary


def _run(sim: CoverageSim, seed: int, steps: int) -> list:
    rng = np.random.default_rng(seed)
    out = [sim.reset(np.random.default_rng(seed))]
    for _ in range(steps):
        out += list(sim.step(rng.uniform(-1, 1, (sim.n, 2)))[:2])
        out += [sim.stats.labels.copy(), sim.stats.mass, sim.stats.centroid, sim.stats.cost,
                sim.stats.adjacency, sim.stats.neighbors, sim.density.copy(),
                np.array([sim.time_cost, sim.rms_response_time])]
    return out


@pytest.mark.parametrize("reward", ["team", "marginal"])
@pytest.mark.parametrize("patch", [0, 3])
def test_step_matches_partition_and_observations(reward, patch):
    """What a step returns and stores equals the public pieces called one by one."""
    sim = CoverageSim(scenarios.paper(), reward=reward, risk_patch=patch)
    sim.reset(np.random.default_rng(1))
    rng = np.random.default_rng(2)
    for _ in range(5):
        obs, rew, _ = sim.step(rng.uniform(-1, 1, (4, 2)))
        ref = partition(sim.positions, sim.scenario.speeds_array,
                        sim.scenario.risk.grid(sim.time), sim.scenario.side,
                        marginal=reward == "marginal")
        np.testing.assert_array_equal(sim.stats.labels, ref.labels)
        for name in ("mass", "centroid", "cost", "adjacency", "neighbors", "marginal"):
            np.testing.assert_array_equal(getattr(sim.stats, name), getattr(ref, name))
        np.testing.assert_array_equal(sim.density, sim.scenario.risk.grid(sim.time))
        np.testing.assert_array_equal(obs, sim.observations())
        h, rms = coverage_summary(ref.cost[None], ref.mass[None])
        assert (sim.time_cost, sim.rms_response_time) == (h[0], rms[0])
        np.testing.assert_array_equal(rew, sim.rewards())
    # The fused call reuses partition()'s compiled kernel rather than specialising its own.
    assert len([sig for sig in _core_serial.signatures if sig[5].dtype == numba.float64]) == 1


def test_two_core_grid_steps_like_one_core():
    """Grids from 500² partition on both cores inside the fused call: the same bits as one."""
    if numba.get_num_threads() < 2:
        pytest.skip("needs two numba threads")
    sc = scenarios.paper(resolution=500)
    both = _run(CoverageSim(sc, risk_patch=3), 3, 3)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = _run(CoverageSim(sc, risk_patch=3), 3, 3)
    finally:
        numba.set_num_threads(threads)
    assert len(both) == len(one)
    for a, b in zip(both, one):
        np.testing.assert_array_equal(a, b)


def test_step_checks_the_action_shape_and_moves_like_advance():
    sim = CoverageSim(scenarios.paper())
    sim.reset(np.random.default_rng(4))
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 2\), got \(3, 2\)"):
        sim.step(np.zeros((3, 2)))
    start, t = sim.positions.copy(), sim.time
    actions = [[0.3, -0.2], [2.0, 0.0], [0.0, 0.0], [-1.0, 1.0]]   # a list, one row to saturate
    sim.step(actions)
    sc = sim.scenario
    velocity, moved = advance(np.array(actions), sc.speeds_array, sc.saturate, start,
                              sc.step_period, sc.disturbance_displacement(t, sc.step_period),
                              sc.side)
    np.testing.assert_array_equal(sim.velocity, velocity)
    np.testing.assert_array_equal(sim.positions, moved)

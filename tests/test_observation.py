"""The observation vector against a direct computation of every entry from the env's state."""

from __future__ import annotations

import numpy as np
import pytest

import tocc_env
from tocc_env import metrics, scenarios


@pytest.mark.parametrize("scenario", [scenarios.paper(), scenarios.randomized(11, n_robots=9)])
def test_every_entry_matches_the_state(scenario):
    env = tocc_env.parallel_env(scenario, n_neighbors=3, risk_patch=5)
    env.reset(seed=4)
    prev = metrics.cells(env.scenario, env.positions, env.time).centroid
    obs, *_ = env.step({a: np.array([0.5, 0.5]) for a in env.agents})
    sc, p, t = env.scenario, env.positions, env.time
    cells = metrics.cells(sc, p, t)
    v = sc.speeds_array
    s = env.layout.slices
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent].astype(float)
        assert o[s["speed"]] == pytest.approx([v[i] / v.max()], rel=1e-6)
        assert o[s["position"]] == pytest.approx(p[i] / sc.side, abs=1e-6)
        assert o[s["centroid_offset"]] == pytest.approx((cells.centroid[i] - p[i]) / sc.side, abs=1e-6)
        cvel = (cells.centroid[i] - prev[i]) / sc.step_period / v.max()
        assert o[s["centroid_velocity"]] == pytest.approx(cvel, rel=1e-5, abs=1e-5)
        assert o[s["mass_share"]] == pytest.approx([cells.mass[i] / cells.mass.sum()], rel=1e-5)
        assert o[s["cost_share"]] == pytest.approx([cells.cost[i] / cells.cost.sum()], rel=1e-5)
        nbrs = sorted({b for a, b in cells.neighbors if a == i} | {a for a, b in cells.neighbors if b == i},
                      key=lambda j: (np.sum((p[j] - p[i]) ** 2), j))[:3]
        block = o[s["neighbors"]].reshape(3, 4)
        for slot in range(3):
            if slot < len(nbrs):
                j = nbrs[slot]
                assert block[slot] == pytest.approx([*((p[j] - p[i]) / sc.side), v[j] / v[i], 1.0],
                                                    abs=1e-6)
            else:
                assert (block[slot] == 0).all()
        assert o[s["elapsed"]] == pytest.approx([t / sc.horizon])
        assert o[s["dispatched"]] == [0.0]
        patch = o[s["risk_patch"]].reshape(5, 5)
        assert patch.max() <= 1.0 and patch.min() >= 0.0
        # the centre of the patch is the robot's own grid cell, inside its own Voronoi cell
        ix, iy = np.minimum((p[i] / sc.side * sc.resolution).astype(int), sc.resolution - 1)
        if cells.labels[iy, ix] == i:
            density = sc.risk.grid(t)
            assert patch[2, 2] == pytest.approx(density[iy, ix] / density.max(), rel=1e-5)


@pytest.mark.parametrize("options, extra", [({"patch": 3}, 9),
                                            ({"patch": 3, "risk_map": 2, "risk_rate": True}, 17)])
def test_layout_slices_cover_the_vector_without_gaps(options, extra):
    layout = tocc_env.ObservationLayout(n_neighbors=4, **options)
    stops = 0
    for sl in layout.slices.values():
        assert sl.start == stops
        stops = sl.stop
    assert stops == layout.size == 27 + extra


def test_bad_layout_options():
    with pytest.raises(ValueError, match="n_neighbors must be >= 0"):
        tocc_env.parallel_env("paper", n_neighbors=-1)
    with pytest.raises(TypeError, match="risk_patch must be an integer"):
        tocc_env.parallel_env("paper", risk_patch=2.5)

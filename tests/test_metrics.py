"""The public metrics against independent references: fine quadrature, finite differences, properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tocc_env import metrics, scenarios


def _brute_force(scenario, positions, t, resolution):
    """H_t, masses and centroids by plain numpy on a fine grid, chunked by rows (no kernel)."""
    h = scenario.side / resolution
    axis = (np.arange(resolution) + 0.5) * h
    speeds = scenario.speeds_array
    n = len(speeds)
    mass, mx, my, cost = (np.zeros(n) for _ in range(4))
    for rows in np.array_split(np.arange(resolution), 16):
        xx, yy = np.meshgrid(axis, axis[rows])
        q = np.stack([xx.ravel(), yy.ravel()], 1)
        psi = scenario.risk.at(q, t) * h * h
        tt = np.linalg.norm(q[None] - positions[:, None], axis=-1) / speeds[:, None]
        owner = tt.argmin(0)
        tmin = tt[owner, np.arange(len(q))]
        mass += np.bincount(owner, psi, n)
        mx += np.bincount(owner, psi * q[:, 0], n)
        my += np.bincount(owner, psi * q[:, 1], n)
        cost += np.bincount(owner, psi * tmin ** 2, n)
    return cost.sum(), mass, np.stack([mx / mass, my / mass], 1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_time_cost_and_centroids_match_fine_quadrature(seed):
    sc = scenarios.paper()
    rng = np.random.default_rng(seed)
    p = rng.uniform(5, 95, size=(4, 2))
    t = float(rng.uniform(0, 60))
    h_ref, m_ref, c_ref = _brute_force(sc, p, t, 1200)
    cells = metrics.cells(sc, p, t)
    assert metrics.time_cost(sc, p, t) == pytest.approx(h_ref, rel=1e-3)
    assert cells.mass == pytest.approx(m_ref, rel=1e-2)   # boundary cells: O(h) per cell
    assert np.abs(cells.centroid - c_ref).max() < 0.25


def test_gradient_eq10_matches_finite_differences():
    sc = scenarios.paper(resolution=800)
    p = np.array([[30.0, 35.0], [70.0, 25.0], [55.0, 70.0], [20.0, 80.0]])
    t = 10.0
    cells = metrics.cells(sc, p, t)
    grad = (2.0 / sc.speeds_array[:, None] ** 2) * cells.mass[:, None] * (p - cells.centroid)
    step = 0.25
    for i in range(4):
        for k in range(2):
            hi, lo = p.copy(), p.copy()
            hi[i, k] += step
            lo[i, k] -= step
            fd = (metrics.time_cost(sc, hi, t) - metrics.time_cost(sc, lo, t)) / (2 * step)
            assert fd == pytest.approx(grad[i, k], rel=2e-3, abs=2e-3 * np.abs(grad).max())


def test_resolution_override_converges():
    sc = scenarios.paper()
    p = np.array([[30.0, 35.0], [70.0, 25.0], [55.0, 70.0], [20.0, 80.0]])
    coarse = metrics.time_cost(sc, p, 5.0, resolution=50)
    fine = metrics.time_cost(sc, p, 5.0, resolution=400)
    default = metrics.time_cost(sc, p, 5.0)
    assert abs(default - fine) < abs(coarse - fine)
    with pytest.raises(ValueError, match="resolution must be an integer >= 2"):
        metrics.time_cost(sc, p, 5.0, resolution=1)


positions_4 = st.lists(st.tuples(st.floats(0, 100), st.floats(0, 100)), min_size=4, max_size=4)


@settings(max_examples=40, deadline=None)
@given(positions_4, st.floats(0, 60), st.lists(st.floats(1, 20), min_size=4, max_size=4))
def test_partition_properties(points, t, speeds):
    sc = scenarios.paper(speeds=speeds)
    p = np.array(points)
    cells = metrics.cells(sc, p, t)
    assert cells.labels.min() >= 0 and cells.labels.max() < 4      # one owner per grid cell
    total = sc.risk.grid(t).sum() * sc.risk.cell_area
    assert cells.mass.sum() == pytest.approx(total, rel=1e-12)
    assert cells.time_cost >= 0 and np.isfinite(cells.centroid).all()
    counts = np.bincount(cells.labels.ravel(), minlength=4)
    assert ((counts > 0) == (cells.mass > 0)).all()


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 100), st.floats(0, 100)), min_size=2, max_size=7))
def test_equal_speeds_give_the_ordinary_voronoi_partition(points):
    p = np.array(points)
    sc = scenarios.paper(speeds=[7.0] * len(p))
    labels = metrics.cells(sc, p, 0.0).labels
    axis = sc.risk.axis
    xx, yy = np.meshgrid(axis, axis)
    d2 = (xx[None] - p[:, 0, None, None]) ** 2 + (yy[None] - p[:, 1, None, None]) ** 2
    nearest = d2.min(0)
    # the owner is a nearest robot (ties may go to any nearest one, broken by index)
    owner_d2 = np.take_along_axis(d2, labels[None].astype(int), 0)[0]
    assert np.allclose(owner_d2, nearest, rtol=1e-12, atol=1e-9)


def test_coincident_robots_give_no_nan():
    sc = scenarios.paper(speeds=[10.0, 10.0, 10.0, 12.0])
    p = np.array([[40.0, 40.0], [40.0, 40.0], [40.0, 40.0], [60.0, 60.0]])
    cells = metrics.cells(sc, p, 0.0)
    assert np.isfinite(cells.centroid).all() and np.isfinite(cells.cost).all()
    assert cells.mass[1] == 0 and cells.mass[2] == 0
    assert cells.centroid[1] == pytest.approx(p[1])
    assert metrics.response_time(sc, p, 0.0).mean > 0


def test_response_time_definitions():
    sc = scenarios.paper()
    p = np.array([[30.0, 35.0], [70.0, 25.0], [55.0, 70.0], [20.0, 80.0]])
    rt = metrics.response_time(sc, p, 3.0)
    cells = metrics.cells(sc, p, 3.0)
    assert rt.rms == pytest.approx(np.sqrt(cells.time_cost / cells.mass.sum()))
    assert 0 < rt.mean <= rt.rms        # Jensen: E[T] <= sqrt(E[T²])


@pytest.mark.parametrize("bad, match", [
    (np.zeros((3, 2)), "shape \\(4, 2\\)"),
    (np.full((4, 2), np.nan), "NaN"),
    (np.array([[1, 1], [2, 2], [3, 3], [150, 3]]), "robots \\[3\\] are outside Q"),
])
def test_metrics_reject_bad_positions(bad, match):
    with pytest.raises(ValueError, match=match):
        metrics.time_cost(scenarios.paper(), bad, 0.0)

"""ψ with a map's static risk layers (zones, raster) and zero outside the free space."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from shapely.geometry import Polygon, box

from tocc_env import scenarios
from tocc_env.paths import LinearPath
from tocc_env.risk import RiskField, RiskObject, gaussian_mass, grid_batch
from tocc_env.scenario import Scenario

OBSTACLES = (((20.0, 20.0), (40.0, 20.0), (40.0, 50.0), (20.0, 50.0)),
             ((60.0, 60.0), (85.0, 62.0), (70.0, 90.0)))
AREA = ((0.0, 0.0), (100.0, 0.0), (100.0, 70.0), (70.0, 100.0), (0.0, 100.0))
ZONE = ((50.0, 0.0), (100.0, 0.0), (100.0, 30.0))
RASTER = ((0.0, 1.0, 2.0), (3.0, 4.0, 5.0))


def _world(**changes) -> Scenario:
    body = {"speeds": (1.0, 2.0), "obstacles": OBSTACLES, "area": AREA, "resolution": 100,
            "objects": (RiskObject(5.0, 10.0, LinearPath((30.0, 35.0), (1.0, 0.5))),
                        RiskObject(2.0, 6.0, LinearPath((70.0, 20.0), (0.0, 0.0)))),
            "risk_zones": ((2.0, ZONE),), "risk_raster": RASTER}
    body.update(changes)
    return Scenario(**body)


def _centres(field: RiskField) -> np.ndarray:
    x, y = np.meshgrid(field.axis, field.axis)
    return np.stack([x.ravel(), y.ravel()], axis=1)


def _fine(field: RiskField, t: float, n: int = 1000) -> tuple[np.ndarray, float]:
    """ψ on an n × n midpoint grid by at(), and its cell area: the quadrature reference."""
    h = field.side / n
    ax = (np.arange(n) + 0.5) * h
    x, y = np.meshgrid(ax, ax)
    return field.at(np.stack([x.ravel(), y.ravel()], axis=1), t).reshape(n, n), h * h


def _old_sample(field: RiskField, rng, t, count):
    """The exact sampler as it was before the layers, copied: the reference for its draws."""
    def cdf(z):
        return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))

    weights = [field.base_risk * field.side * field.side]
    for (cx, cy), obj in zip(field.centers(t), field.objects):
        s = obj.sigma
        px = cdf((field.side - cx) / s) - cdf(-cx / s)
        py = cdf((field.side - cy) / s) - cdf(-cy / s)
        weights.append(obj.amplitude * 2.0 * math.pi * s * s * px * py)
    weights = np.array(weights)
    comp = rng.choice(len(weights), size=count, p=weights / weights.sum())
    out = rng.uniform(0.0, field.side, size=(count, 2))
    centers = field.centers(t)
    for j in range(1, len(weights)):
        idx = np.flatnonzero(comp == j)
        for axis in (0, 1):
            todo = idx
            while todo.size:
                draw = rng.normal(centers[j - 1, axis], field.objects[j - 1].sigma, size=todo.size)
                ok = (draw >= 0.0) & (draw <= field.side)
                out[todo[ok], axis] = draw[ok]
                todo = todo[~ok]
    return out


# ---- the grid and the points ----------------------------------------------------------------
@pytest.mark.parametrize("t", [0.0, 7.5])
def test_grid_and_at_agree_at_the_cell_centres(t):
    field = _world().risk
    assert field.layered and field.free is not None and field.static is not None
    grid = field.grid(t)
    np.testing.assert_allclose(field.at(_centres(field), t).reshape(grid.shape), grid,
                               rtol=1e-12, atol=0.0)
    # The static layer is the same bits on both sides.
    x, y = _centres(field).T
    assert np.array_equal(field._static_at(x, y).reshape(grid.shape), field.static)


def test_psi_is_exactly_zero_outside_free_space():
    sc = _world()
    grid = sc.risk.grid(3.0)
    mask = sc.free_space.mask
    assert (grid[~mask] == 0.0).all() and not np.signbit(grid).any()
    assert (grid[mask] > 0.0).all()   # base risk 0.1 everywhere in free space
    # Cells inside each obstacle and outside the area, named by where their centre lies.
    field = sc.risk
    for iy, ix in [(35, 30), (70, 72), (95, 95)]:
        q = (field.axis[ix], field.axis[iy])
        assert sc.where_blocked(q), q
        assert grid[iy, ix] == 0.0
        assert field.at(np.array([q]), 3.0)[0] == 0.0
    # A point of an obstacle between cell centres, and one past the area.
    assert field.at(np.array([[30.3, 30.7], [99.0, 99.0]]), 3.0).tolist() == [0.0, 0.0]


def test_zone_values_land_inside_the_zone():
    square = ((0, 0), (30, 0), (30, 30), (0, 30))
    sc = Scenario(speeds=(1.0,), base_risk=0.0, resolution=50,
                  risk_zones=((2.5, ZONE), (1.0, square)))
    field = sc.risk
    assert field.free is None and field.static is not None
    grid = field.grid(0.0)
    x, y = np.meshgrid(field.axis, field.axis)
    in_zone = shapely.contains_xy(Polygon(ZONE), x, y)
    in_box = (x < 30) & (y < 30)
    np.testing.assert_array_equal(grid, 2.5 * in_zone + 1.0 * in_box)
    pts = np.array([[90.0, 5.0], [60.0, 25.0], [10.0, 10.0]])
    assert field.at(pts, 0.0).tolist() == [2.5, 0.0, 1.0]
    assert field.component_masses(0.0).tolist() == pytest.approx(
        [0.0, 2.5 * Polygon(ZONE).area, 900.0], rel=1e-12)


def test_raster_row_zero_is_at_the_bottom_and_column_zero_at_the_left():
    sc = Scenario(speeds=(1.0,), base_risk=0.0, resolution=40,
                  risk_raster=((1.0, 2.0), (3.0, 4.0)))
    field = sc.risk
    grid = field.grid(0.0)
    # density[iy, ix]: iy = 0 is y near 0, ix = 0 is x near 0.
    assert grid[0, 0] == 1.0 and grid[0, -1] == 2.0 and grid[-1, 0] == 3.0 and grid[-1, -1] == 4.0
    np.testing.assert_array_equal(grid[:20, :20], 1.0)
    np.testing.assert_array_equal(grid[20:, 20:], 4.0)
    pts = np.array([[25.0, 25.0], [75.0, 25.0], [25.0, 75.0], [75.0, 75.0]])
    assert field.at(pts, 0.0).tolist() == [1.0, 2.0, 3.0, 4.0]
    # A raster coarser than the grid, with pixels that are not square: each cell centre takes
    # the pixel holding it.
    raster = np.arange(15.0).reshape(3, 5)
    field = RiskField(100.0, 30, 0.0, (), raster=raster)
    grid = field.grid(0.0)
    for iy in range(30):
        for ix in range(30):
            assert grid[iy, ix] == raster[iy // 10, ix // 6]


def test_component_masses_are_the_free_space_masses():
    field = _world().risk
    masses = field.component_masses(2.0)
    assert masses.shape == (1 + 2 + 1 + 1,)
    fine, area = _fine(field, 2.0, n=2000)
    assert masses.sum() == pytest.approx(fine.sum() * area, rel=2e-4)
    free = field.free.shape
    assert masses[0] == pytest.approx(0.1 * free.area, rel=1e-12)
    assert masses[3] == pytest.approx(2.0 * Polygon(ZONE).intersection(free).area, rel=1e-12)
    # Each object's mass in free space against a fine quadrature of it alone.
    x, y = np.meshgrid(*(2 * [(np.arange(2000) + 0.5) * 0.05]))
    inside = shapely.contains_xy(free, x, y)
    for (cx, cy), obj, m in zip(field.centers(2.0), field.objects, masses[1:3]):
        g = obj.amplitude * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * obj.sigma ** 2))
        assert m == pytest.approx((g * inside).sum() * 0.05 ** 2, rel=1e-5)


def test_gaussian_mass_is_exact():
    square = box(0.0, 0.0, 100.0, 100.0)
    field = RiskField(100.0, 10, 0.0, (RiskObject(5.0, 10.0, LinearPath((20, 70), (0, 0))),
                                       RiskObject(3.0, 0.3, LinearPath((0.1, 99.95), (0, 0))),
                                       RiskObject(1.0, 400.0, LinearPath((50, 50), (0, 0)))))
    erf = field.component_masses(0.0)[1:]
    for c, obj, ref in zip(field.centers(0.0), field.objects, erf):
        assert gaussian_mass(square, c, obj.amplitude, obj.sigma) == pytest.approx(ref, rel=1e-13)
    # A tiny Gaussian well inside, at a corner (a quarter), and in a hole (none of it).
    assert gaussian_mass(square, (50, 50), 1.0, 1e-3) == pytest.approx(2e-6 * math.pi, rel=1e-12)
    assert gaussian_mass(square, (0, 0), 1.0, 1e-3) == pytest.approx(0.5e-6 * math.pi, rel=1e-12)
    holed = Polygon(square.exterior.coords, [[(30, 30), (60, 30), (60, 60), (30, 60)]])
    assert abs(gaussian_mass(holed, (45, 45), 1.0, 1.0)) < 1e-12


# ---- sampling -------------------------------------------------------------------------------
def test_samples_follow_psi_in_free_space():
    field = _world().risk
    rng = np.random.default_rng(0)
    pts = field.sample(rng, 4.0, 200_000)
    assert field.free.contains(pts).all()
    fine, _ = _fine(field, 4.0)
    bins = 20
    expected = fine.reshape(bins, 50, bins, 50).sum(axis=(1, 3))
    expected *= len(pts) / expected.sum()
    counts, _, _ = np.histogram2d(pts[:, 1], pts[:, 0], bins=bins, range=[[0, 100], [0, 100]])
    assert counts[expected == 0].sum() == 0   # nothing where ψ is zero on the whole bin
    ok = expected > 5
    chi2 = float(((counts[ok] - expected[ok]) ** 2 / expected[ok]).sum())
    dof = int(ok.sum()) - 1
    print(f"chi2 = {chi2:.1f} on {dof} degrees of freedom, p = {stats.chi2.sf(chi2, dof):.3f}")
    assert stats.chi2.sf(chi2, dof) > 1e-3, (chi2, dof)
    # The first moments against the quadrature.
    x, y = np.meshgrid(*(2 * [(np.arange(1000) + 0.5) * 0.1]))
    mean = np.array([(fine * x).sum(), (fine * y).sum()]) / fine.sum()
    np.testing.assert_allclose(pts.mean(axis=0), mean, atol=0.2)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), t=st.floats(0.0, 60.0), count=st.integers(1, 40))
def test_samples_never_leave_free_space(seed, t, count):
    field = _world().risk
    pts = field.sample(np.random.default_rng(seed), t, count)
    assert pts.shape == (count, 2)
    assert shapely.contains_xy(field.free.shape, pts[:, 0], pts[:, 1]).all()
    assert (field.at(pts, t) > 0).all()


def test_a_raster_alone_is_sampled_by_its_pixels():
    field = RiskField(100.0, 20, 0.0, (), raster=((0.0, 1.0), (0.0, 3.0)))
    pts = field.sample(np.random.default_rng(1), 0.0, 40_000)
    assert (pts[:, 0] >= 50).all()
    assert (pts[:, 1] >= 50).mean() == pytest.approx(0.75, abs=0.01)


def test_psi_with_no_mass_in_free_space_is_refused():
    inside = ((22.0, 22.0), (38.0, 22.0), (38.0, 48.0), (22.0, 48.0))
    sc = _world(base_risk=0.0, objects=(), risk_raster=None, risk_zones=((3.0, inside),))
    assert sc.risk.component_masses(0.0).sum() == 0.0
    with pytest.raises(ValueError, match="zero mass"):
        sc.risk.sample(np.random.default_rng(0), 0.0, 1)


# ---- the plain field stays as it was --------------------------------------------------------
def test_no_layers_gives_the_same_bits_and_draws():
    sc = scenarios.paper()
    field = sc.risk
    assert not field.layered and field.free is None and field.static is None
    plain = RiskField(sc.side, sc.resolution, sc.base_risk, sc.objects)
    explicit = RiskField(sc.side, sc.resolution, sc.base_risk, sc.objects, zones=(), raster=None,
                         free=None)
    pts = np.random.default_rng(2).uniform(0, 100, size=(64, 2))
    for t in (0.0, 13.37, 59.0):
        grids = [f.grid(t) for f in (field, plain, explicit)]
        assert all(np.array_equal(grids[0], g) for g in grids[1:])
        assert np.array_equal(field.at(pts, t), plain.at(pts, t))
        assert np.array_equal(field.component_masses(t), plain.component_masses(t))
        draws = [f.sample(np.random.default_rng(9), t, 300) for f in (field, plain, explicit)]
        reference = _old_sample(plain, np.random.default_rng(9), t, 300)
        assert all(np.array_equal(reference, d) for d in draws)
        # The rest of the stream is where the old sampler left it, too.
        a, b = np.random.default_rng(4), np.random.default_rng(4)
        field.sample(a, t, 10)
        _old_sample(plain, b, t, 10)
        assert a.random() == b.random()


def test_grid_batch_applies_each_fields_layers():
    worlds = [_world().risk, scenarios.paper(resolution=100).risk,
              _world(obstacles=(), area=None).risk]
    times = [1.0, 2.0, 3.0]
    out = np.empty((3, 100, 100))
    grid_batch(worlds, times, out)
    for f, t, g in zip(worlds, times, out):
        assert np.array_equal(f.grid(t), g)


def test_the_scenario_passes_its_layers():
    sc = _world(obstacles=(), area=None)   # layers in the square: no free-space mask
    assert not sc.geodesic and sc.risk.free is None and sc.risk.static is not None
    assert _world().risk.free is _world().free_space
    assert scenarios.paper().risk.free is None

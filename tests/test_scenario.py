"""Scenario validation, dict / TOML round trips, presets and the risk field."""

from __future__ import annotations

import math

import numpy as np
import pytest

import tocc_env
from tocc_env import Scenario, scenarios
from tocc_env.paths import CirclePath, LinearPath, WaypointPath
from tocc_env.risk import RiskField, RiskObject, grid_batch


def test_paper_preset_matches_section_5():
    sc = scenarios.paper()
    assert sc.side == 100.0 and sc.speeds == (8.0, 10.0, 12.0, 9.0)
    assert sc.dt == 0.01 and sc.horizon == 60.0 and sc.resolution == 100 and sc.rho == 1.2
    assert sc.max_steps == 6000
    for t in (0.0, 7.3, 60.0):
        m1, m2 = sc.risk.centers(t)
        assert m1 == pytest.approx([30 - 10 * math.sin(t / 15), 30 + 10 * math.cos(t / 15)])
        assert m2 == pytest.approx([90 - 0.5 * t, 90 - 0.5 * t])
        q = np.array([[12.0, 40.0], [55.0, 61.0]])
        expect = (0.1 + 5 * np.exp(-((q - m1) ** 2).sum(1) / 200)
                  + 3 * np.exp(-((q - m2) ** 2).sum(1) / 200))
        assert sc.risk.at(q, t) == pytest.approx(expect, rel=1e-12)
        assert sc.disturbance_at(t) == pytest.approx([math.sin(t), math.cos(t)])


def test_grid_density_equals_pointwise():
    sc = scenarios.paper()
    grid = sc.risk.grid(13.0)
    axis = sc.risk.axis
    xx, yy = np.meshgrid(axis, axis)
    pts = np.stack([xx.ravel(), yy.ravel()], 1)
    assert grid.ravel() == pytest.approx(sc.risk.at(pts, 13.0), rel=1e-12)


def _grid_reference(field, t):
    """ψ on the grid the plain way: libm exp (math.exp, as the kernel's np.exp), then the base
    plus one object's outer product at a time."""
    out = np.full((field.resolution, field.resolution), field.base_risk)
    for (cx, cy), amp, k in zip(field.centers(t), field._amplitudes, field._inv_two_sigma2):
        gx = np.array([math.exp(-k * ((a - cx) * (a - cx))) for a in field.axis])
        gy = np.array([amp * math.exp(-k * ((a - cy) * (a - cy))) for a in field.axis])
        out = out + np.multiply.outer(gy, gx)
    return out


@pytest.mark.parametrize("m", [0, 1, 2, 3, 4, 5])
def test_grid_is_bit_identical_to_the_per_object_sum(m):
    # The kernel adds two objects per pass and shares exps on the diagonal; neither may change a
    # bit of ((base + p0) + p1) + ….
    rng = np.random.default_rng(m)
    objects = []
    for j in range(m):
        c = tuple(float(v) for v in rng.uniform(-10.0, 110.0, size=2))
        if j % 2:
            c = (c[0], c[0])   # on the diagonal
        objects.append(RiskObject(float(rng.uniform(0.0, 6.0)), float(rng.uniform(3.0, 20.0)),
                                  LinearPath(c, (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2))))))
    field = RiskField(100.0, 37, 0.1, tuple(objects))
    for t in (0.0, 3.7):
        assert field.grid(t).tobytes() == _grid_reference(field, t).tobytes()
    paper = scenarios.paper().risk
    assert paper.grid(3.0).tobytes() == _grid_reference(paper, 3.0).tobytes()


def test_grid_batch_is_bit_identical_to_grid():
    fields = [scenarios.paper().risk] + [scenarios.randomized(s).risk for s in range(12)]
    fields = [f for f in fields if (f.side, f.resolution) == (100.0, 100)]
    assert {len(f.objects) for f in fields} >= {0, 1, 2, 3}
    times = np.linspace(0.0, 50.0, len(fields))
    out = grid_batch(fields, times, np.empty((len(fields), 100, 100)))
    for f, t, o in zip(fields, times, out):
        assert o.tobytes() == f.grid(float(t)).tobytes()


def test_disturbance_displacement_is_the_integral():
    sc = scenarios.paper()
    t, dur = 2.3, 0.7
    taus = np.linspace(t, t + dur, 20001)
    d = np.array([sc.disturbance_at(x) for x in taus])
    integral = np.trapezoid(d, taus, axis=0)
    assert sc.disturbance_displacement(t, dur) == pytest.approx(integral, abs=1e-8)


def test_replace_validates_and_scales():
    sc = scenarios.paper().replace(speeds=[10.0] * 64)
    assert sc.n_robots == 64
    with pytest.raises(ValueError, match="speeds\\[2\\] must be > 0"):
        scenarios.paper().replace(speeds=[8.0, 10.0, -12.0, 9.0])
    with pytest.raises(ValueError, match="did you mean 'speeds'"):
        scenarios.paper().replace(sped=[1.0])


@pytest.mark.parametrize("changes, match", [
    ({"side": -1.0}, "side must be > 0"),
    ({"speeds": []}, "at least one robot"),
    ({"speeds": [float("nan")]}, "finite"),
    ({"speeds": "fast"}, "sequence of numbers"),
    ({"initial_positions": [(1, 1), (2, 2), (3, 3), (101, 5)]}, "outside Q"),
    ({"initial_positions": [(1, 1)]}, "1 entries but there are 4 robots"),
    ({"dt": 0.0}, "dt must be > 0"),
    ({"horizon": 0.015}, "whole number of env steps"),
    ({"resolution": 1}, "resolution must be >= 2"),
    ({"resolution": 10.5}, "resolution must be an integer"),
    ({"accident_rate": -0.1}, "accident_rate must be >= 0"),
    ({"dwell_time": -1.0}, "dwell_time must be >= 0"),
    ({"base_risk": -0.1}, "base_risk must be >= 0"),
    ({"frame_skip": 0}, "frame_skip must be >= 1"),
])
def test_bad_values_are_rejected_with_clear_messages(changes, match):
    with pytest.raises((ValueError, TypeError), match=match):
        scenarios.paper().replace(**changes)


def test_dict_and_toml_round_trip(tmp_path):
    sc = scenarios.randomized(3, n_robots=5)
    assert Scenario.from_dict(sc.to_dict()) == sc
    text = """
name = "toml"
side = 50.0
speeds = [5.0, 6.0]
horizon = 10.0
[[objects]]
amplitude = 2.0
sigma = 4.0
path = { kind = "waypoints", waypoints = [[10, 10], [40, 10], [25, 40]], speed = 1.0 }
"""
    f = tmp_path / "s.toml"
    f.write_text(text)
    loaded = Scenario.from_toml(f)
    assert loaded.side == 50.0 and loaded.n_robots == 2
    assert isinstance(loaded.objects[0].path, WaypointPath)
    f.write_text(text.replace("horizon", "horizn"))
    with pytest.raises(ValueError, match="unknown scenario key 'horizn'.*did you mean 'horizon'"):
        Scenario.from_toml(f)
    f.write_text(text.replace("sigma", "sgma"))
    with pytest.raises(ValueError, match="unknown object key 'sgma'"):
        Scenario.from_toml(f)
    f.write_text(text.replace('"waypoints", waypoints', '"spiral", waypoints'))
    with pytest.raises(ValueError, match="unknown path kind 'spiral'"):
        Scenario.from_toml(f)


def test_paths():
    assert LinearPath((90, 90), (-0.5, -0.5)).position(10, 100) == pytest.approx((85, 85))
    # bouncing off the wall x = 100: 95 + 10 = 105 -> 95
    assert LinearPath((95, 50), (1, 0)).position(10, 100) == pytest.approx((95, 50))
    assert LinearPath((5, 50), (-1, 0)).position(10, 100) == pytest.approx((5, 50))
    c = CirclePath((0, 0), 2, 1.0, 0.0)
    assert c.position(math.pi / 2, 100) == pytest.approx((0, 2), abs=1e-12)
    w = WaypointPath(((0, 0), (10, 0)), 1.0)
    assert w.position(5, 100) == pytest.approx((5, 0))
    assert w.position(15, 100) == pytest.approx((5, 0))   # on the way back
    assert w.position(20, 100) == pytest.approx((0, 0))


def test_randomized_family_is_seeded_and_varied():
    a, b = scenarios.randomized(7), scenarios.randomized(7)
    assert a == b
    sizes = {scenarios.randomized(s).n_robots for s in range(40)}
    assert min(sizes) >= 2 and max(sizes) <= 16 and len(sizes) > 5
    kinds = {o.path.kind for s in range(40) for o in scenarios.randomized(s).objects}
    assert kinds == {"circle", "linear", "waypoints"}
    fam = scenarios.RandomizedFamily(n_robots=6)
    rng = np.random.default_rng(1)
    assert fam.sample(rng).n_robots == 6
    with pytest.raises(ValueError, match="unknown scenario key"):
        scenarios.RandomizedFamily(n_robots=3, changes={"dtt": 0.1})


def test_sampling_follows_the_density():
    field = RiskField(100.0, 100, 0.1, (RiskObject(5.0, 10.0, LinearPath((20, 70), (0, 0))),))
    pts = field.sample(np.random.default_rng(0), 0.0, 40000)
    assert ((pts >= 0) & (pts <= 100)).all()
    # mass fraction inside a box around the object, by Monte Carlo and by quadrature
    inside = ((np.abs(pts[:, 0] - 20) < 10) & (np.abs(pts[:, 1] - 70) < 10)).mean()
    grid = field.grid(0.0)
    ax = field.axis
    box = (np.abs(ax - 20) < 10)[None, :] & (np.abs(ax - 70) < 10)[:, None]
    assert inside == pytest.approx(grid[box].sum() / grid.sum(), abs=0.01)
    assert field.component_masses(0.0).sum() == pytest.approx(grid.sum() * field.cell_area, rel=1e-4)


def test_risk_field_refuses_a_density_that_could_overflow():
    # The env's compiled step relies on ψ being finite and non-negative without checking it.
    still = LinearPath((50.0, 50.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="plus the objects' amplitudes"):
        RiskField(100.0, 10, 1.0, (RiskObject(1e308, 5.0, still), RiskObject(1e308, 5.0, still)))
    with pytest.raises(ValueError, match="plus the objects' amplitudes"):
        RiskField(100.0, 10, -1.0, ())
    with pytest.raises(ValueError, match="sigma is too small"):
        RiskField(100.0, 10, 0.1, (RiskObject(1.0, 1e-160, still),))
    huge = scenarios.paper(objects=[{"amplitude": 1e308, "sigma": 5.0,
                                     "path": {"kind": "linear", "start": [50, 50],
                                              "velocity": [0, 0]}}] * 2)
    with pytest.raises(ValueError, match="so that ψ stays finite"):
        tocc_env.parallel_env(huge).reset(seed=0)


def test_accidents_need_robots_faster_than_the_disturbance():
    with pytest.raises(ValueError, match="accident_rate > 0 needs every robot faster"):
        scenarios.paper(accident_rate=0.5, disturbance=8.0)
    assert scenarios.paper(disturbance=8.0).accident_rate == 0   # phase 1 alone is fine

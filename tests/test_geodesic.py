"""The geodesic partition kernel against the independent visibility-graph reference
(tests/_visibility_reference.py), its gradient against finite differences of H_t, the convex
case against the Euclidean reference, and its permutation / ``active`` / disconnected cases."""

from __future__ import annotations

import numpy as np
import pytest
from _visibility_reference import WORLDS, Reference, free_points, random_rectangles

from tocc_env import scenarios
from tocc_env.geodesic import _NEAR, _wraps, geodesic_partition
from tocc_env.geometry import free_space, square
from tocc_env.partition import partition_numpy

TOL = 5e-3          # the bound on H_t, masses, centroids (relative; centroids to the side)
LABELS = 0.995      # the bound on the share of free cells labelled alike
MAPS = ("warehouse", "campus", "harbour")
_CACHE: dict = {}


def density(sc, seed=0):
    """A smooth risk field with a few bumps, zero outside free space."""
    rng = np.random.default_rng(seed)
    n, side = sc.resolution, sc.side
    c = (np.arange(n) + 0.5) * side / n
    X, Y = np.meshgrid(c, c)
    psi = np.full((n, n), 0.1)
    for _ in range(3):
        m = rng.uniform(0, side, 2)
        s = rng.uniform(0.08, 0.2) * side
        psi += rng.uniform(1, 5) * np.exp(-((X - m[0]) ** 2 + (Y - m[1]) ** 2) / (2 * s * s))
    return psi * sc.free_space.mask


def world(name):
    """(scenario, reference) of a named world, ``"random<seed>"`` or a map preset."""
    if name not in _CACHE:
        if name in MAPS:
            try:
                sc = scenarios.get(name)
            except (ValueError, KeyError) as e:
                pytest.skip(f"map preset {name!r} is not available yet: {e}")
            # Shortest paths only bend at reflex corners: the reference may skip the others.
            ref = Reference.from_scenario(sc, all_corners=len(sc.free_space.edges) <= 80)
        else:
            if name.startswith("random"):
                changes = {"obstacles": random_rectangles(np.random.default_rng(int(name[6:])))}
            else:
                changes = WORLDS[name]
            sc = scenarios.paper(**changes)
            ref = Reference.from_scenario(sc)
        _CACHE[name] = sc, ref
    return _CACHE[name]


def robots(sc, ref, N, seed, margin=0.0):
    rng = np.random.default_rng(seed)
    return free_points(ref, rng, N, margin), rng.uniform(5.0, 14.0, N)


def compare(g, r, mask, side):
    """Kernel vs reference: label agreement and the worst relative errors, as a dict."""
    agree = float((g.labels[mask] == r.labels[mask]).mean())

    def rel(a, b):   # zero where both are 0 (inactive robots) or both inf (a sole coverer)
        if a is None:
            return 0.0
        same = (a == b)
        with np.errstate(invalid="ignore", divide="ignore"):
            err = np.where(same, 0.0, np.abs(a - b) / np.abs(b))
        return float(np.max(err))

    gnorm = np.hypot(*r.gradient.T)
    moving = gnorm > 0
    return {
        "labels": agree,
        "H_t": abs(g.cost.sum() - r.cost.sum()) / r.cost.sum(),
        "mass": rel(g.mass, r.mass),
        "centroid": float(np.abs(g.centroid - r.centroid).max() / side),
        "cost": rel(g.cost, r.cost),
        "marginal": rel(g.marginal, r.marginal),
        "mean_time": rel(g.mean_time, r.mean_time),
        "gradient": float(np.max(np.hypot(*(g.gradient - r.gradient).T)[moving] / gnorm[moving])),
    }


CASES = [("mixed", 6, 0), ("diagonal", 4, 1), ("U", 5, 2), ("U+obstacle", 8, 3),
         ("random0", 4, 4), ("random1", 6, 5), ("random2", 8, 6), ("random3", 5, 7)]


@pytest.mark.parametrize("name, N, seed", CASES)
def test_matches_the_visibility_graph_reference(name, N, seed):
    sc, ref = world(name)
    fs = sc.free_space
    pos, v = robots(sc, ref, N, seed)
    psi = density(sc, seed)
    g = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    r = ref.partition(pos, v, psi)
    # The world makes robots go round: many cells are not in sight of their owner.
    direct = np.hypot(*(ref.cells[None, :, :] - pos[:, None, :]).transpose(2, 0, 1))
    owner = r.labels[ref.mask]
    detour = r.times[owner, np.arange(owner.size)] * v[owner] > direct[owner, np.arange(
        owner.size)] + 1e-6
    assert detour.mean() > 0.02, detour.mean()
    np.testing.assert_array_equal(g.labels[~ref.mask], -1)
    e = compare(g, r, ref.mask, sc.side)
    assert e["labels"] >= LABELS, e
    for key in ("H_t", "mass", "centroid", "cost", "marginal", "mean_time"):
        assert e[key] <= TOL, (key, e)
    assert e["gradient"] <= 1e-2, e
    assert g.gradient.shape == (N, 2)
    # Both sides are exact shortest paths (up to their corners' nudges): far inside the bounds.
    assert e["H_t"] <= 1e-4 and e["labels"] >= 0.999, e


@pytest.mark.parametrize("name, N, seed", [("warehouse", 4, 11), ("campus", 6, 12),
                                           ("harbour", 8, 13)])
def test_matches_the_reference_on_the_maps(name, N, seed):
    sc, ref = world(name)
    fs = sc.free_space
    pos, v = robots(sc, ref, N, seed)
    for psi in (density(sc, seed), sc.risk.grid(0.0) * fs.mask):   # bumps; the map's own ψ
        g = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
        r = ref.partition(pos, v, psi)
        np.testing.assert_array_equal(g.labels[~ref.mask], -1)
        e = compare(g, r, ref.mask, sc.side)
        assert e["labels"] >= LABELS, e
        for key in ("H_t", "mass", "centroid", "cost", "marginal", "mean_time"):
            assert e[key] <= TOL, (key, e)
        assert e["gradient"] <= 1e-2, e


# -- the gradient ------------------------------------------------------------------------------

@pytest.mark.parametrize("name, seed", [("mixed", 1), ("U+obstacle", 2), ("random1", 3)])
def test_gradient_matches_finite_differences_of_H_t(name, seed):
    sc, ref = world(name)
    fs = sc.free_space
    N = 5
    pos, v = robots(sc, ref, N, seed, margin=2.0)   # robots clear of walls and corners
    psi = density(sc, seed)
    g = geodesic_partition(pos, v, psi, fs)

    def H(p):
        return geodesic_partition(p, v, psi, fs).cost.sum()

    step = 0.05   # m, a twentieth of a cell: few labels flip
    fd = np.zeros((N, 2))
    for i in range(N):
        for k in range(2):
            a, b = pos.copy(), pos.copy()
            a[i, k] += step
            b[i, k] -= step
            fd[i, k] = (H(a) - H(b)) / (2 * step)
    norm = np.hypot(*g.gradient.T)
    err = np.hypot(*(fd - g.gradient).T) / norm
    assert (err < 0.02).all(), err
    # The obstacles matter: eq. (10)'s (2/v²) M (p − C), the in-sight gradient, is off for some
    # robot by far more than the tolerance.
    eq10 = 2.0 / v[:, None] ** 2 * g.mass[:, None] * (pos - g.centroid)
    assert (np.hypot(*(eq10 - g.gradient).T) / norm).max() > 0.1


# -- the convex case ---------------------------------------------------------------------------

@pytest.mark.parametrize("N, seed", [(1, 0), (4, 1), (9, 2)])
def test_without_obstacles_it_is_the_euclidean_partition(N, seed):
    fs = free_space(100.0, square(100.0), (), 100)
    assert len(fs.vertices) == 0
    rng = np.random.default_rng(seed)
    pos, v = rng.uniform(0, 100, (N, 2)), rng.uniform(5, 14, N)
    psi = rng.uniform(0, 1, (100, 100))
    g = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    r = partition_numpy(pos, v, psi, 100.0, marginal=True, mean_time=True)
    assert (g.labels == r.labels).mean() >= 0.999
    for key in ("mass", "cost", "mean_time", "marginal"):
        np.testing.assert_allclose(getattr(g, key), getattr(r, key), rtol=1e-9, atol=0,
                                   err_msg=key)
    np.testing.assert_allclose(g.centroid, r.centroid, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(g.adjacency, r.adjacency)
    np.testing.assert_array_equal(g.neighbors, r.neighbors)
    # In sight everywhere: the gradient is eq. (10), (2/v²) M_i (p_i − C_i).
    eq10 = 2.0 / v[:, None] ** 2 * r.mass[:, None] * (pos - r.centroid)
    np.testing.assert_allclose(g.gradient, eq10, rtol=1e-9, atol=1e-9 * np.abs(eq10).max())


# -- structure ---------------------------------------------------------------------------------

def test_relabelling_the_robots_permutes_the_results():
    sc, ref = world("mixed")
    fs = sc.free_space
    pos, v = robots(sc, ref, 7, 21)
    psi = density(sc, 21)
    perm = np.random.default_rng(5).permutation(7)
    a = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    b = geodesic_partition(pos[perm], v[perm], psi, fs, marginal=True, mean_time=True)
    free = b.labels >= 0
    np.testing.assert_array_equal(perm[b.labels[free]], a.labels[free])
    np.testing.assert_array_equal(b.labels < 0, a.labels < 0)
    for key in ("mass", "centroid", "cost", "marginal", "mean_time", "gradient"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key)[perm], rtol=1e-12,
                                   atol=1e-12, err_msg=key)
    np.testing.assert_array_equal(b.adjacency, a.adjacency[np.ix_(perm, perm)])


def test_inactive_robots_own_nothing():
    sc, ref = world("U+obstacle")
    fs = sc.free_space
    pos, v = robots(sc, ref, 6, 8)
    psi = density(sc, 8)
    act = np.array([True, False, True, True, False, True])
    a = geodesic_partition(pos, v, psi, fs, active=act, marginal=True, mean_time=True)
    s = geodesic_partition(pos[act], v[act], psi, fs, marginal=True, mean_time=True)
    idx = np.flatnonzero(act)
    free = s.labels >= 0
    np.testing.assert_array_equal(a.labels[free], idx[s.labels[free]])
    assert not np.isin(a.labels, np.flatnonzero(~act)).any()
    for key in ("mass", "centroid", "cost", "marginal", "mean_time", "gradient"):
        np.testing.assert_allclose(getattr(a, key)[act], getattr(s, key), rtol=1e-12,
                                   atol=1e-12, err_msg=key)
    for key in ("mass", "cost", "mean_time", "marginal"):
        np.testing.assert_array_equal(getattr(a, key)[~act], 0.0, err_msg=key)
    np.testing.assert_array_equal(a.centroid[~act], pos[~act])
    np.testing.assert_array_equal(a.gradient[~act], 0.0)
    assert not a.adjacency[~act].any()
    r = ref.partition(pos, v, psi, active=act)
    e = compare(a, r, ref.mask, sc.side)
    assert e["labels"] >= LABELS and e["H_t"] <= TOL, e
    # One active robot: its marginal is infinite, as partition() says.
    one = np.zeros(6, dtype=bool)
    one[2] = True
    m = geodesic_partition(pos, v, psi, fs, active=one, marginal=True).marginal
    assert m[2] == np.inf and (m[~one] == 0).all()
    with pytest.raises(ValueError, match="active"):
        geodesic_partition(pos, v, psi, fs, active=np.zeros(6, dtype=bool))


def test_density_outside_free_space_is_ignored():
    sc, ref = world("random2")
    fs = sc.free_space
    pos, v = robots(sc, ref, 5, 9)
    psi = density(sc, 9)
    noisy = psi + 7.0 * ~fs.mask
    a = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    b = geodesic_partition(pos, v, noisy, fs, marginal=True, mean_time=True)
    for key in ("labels", "mass", "centroid", "cost", "marginal", "mean_time", "gradient"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.mass.sum() == pytest.approx(psi.sum() * (sc.side / sc.resolution) ** 2, rel=1e-12)


def test_disconnected_pieces():
    wall = ((-5.0, 40.0), (105.0, 40.0), (105.0, 50.0), (-5.0, 50.0))
    sc = scenarios.paper(obstacles=(wall, ((30.0, 10.0), (45.0, 10.0), (45.0, 30.0))),
                         allow_disconnected=True)
    fs = sc.free_space
    ref = Reference.from_scenario(sc)
    psi = density(sc, 4)
    pos = np.array([[10.0, 10.0], [60.0, 20.0], [50.0, 35.0], [50.0, 80.0]])
    v = np.array([8.0, 10.0, 12.0, 9.0])
    g = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    r = ref.partition(pos, v, psi)
    e = compare(g, r, ref.mask, sc.side)
    assert e["labels"] >= LABELS and e["H_t"] <= TOL and e["mass"] <= TOL, e
    top = ref.mask & ((np.arange(100) + 0.5)[:, None] > 50)
    assert (g.labels[top] == 3).all()
    # Robot 3 alone covers the top piece: without it that risk is never reached.
    assert g.marginal[3] == np.inf and np.isfinite(g.marginal[:3]).all()
    # No robot in the top piece: nobody owns it, and its risk is in no integral.
    g = geodesic_partition(pos[:3], v[:3], psi, fs)
    assert (g.labels[top] == -1).all()
    assert g.mass.sum() == pytest.approx((psi * (g.labels >= 0)).sum(), rel=1e-12)
    assert g.mass.sum() < psi.sum() * 0.9


def test_bad_inputs_name_the_argument():
    sc, ref = world("square")
    fs = sc.free_space
    pos, v = robots(sc, ref, 3, 0)
    psi = density(sc, 0)
    with pytest.raises(ValueError, match="density"):
        geodesic_partition(pos, v, psi[:50, :50], fs)
    with pytest.raises(ValueError, match="speeds"):
        geodesic_partition(pos, -v, psi, fs)
    with pytest.raises(ValueError, match="positions"):
        geodesic_partition(pos * np.nan, v, psi, fs)


def _each_alone(pos, v, psi, fs, ref):
    """Per robot, alone (the others inactive): the kernel's ∫ t ψ and H_t over the reference's."""
    out = []
    for i in range(len(pos)):
        one = np.arange(len(pos)) == i
        g = geodesic_partition(pos, v, psi, fs, active=one, mean_time=True)
        r = ref.partition(pos, v, psi, active=one)
        out.append((g.mean_time[i] / r.mean_time[i] - 1, g.cost.sum() / r.cost.sum() - 1))
    return np.abs(np.array(out))


def test_sight_lines_along_walls_and_from_grid_points_match_the_reference():
    # Robots on the extensions of walls (their sight lines graze the walls' ends), a millimetre
    # from a wall, and on grid points / cell centres.
    sc, ref = world("diagonal")
    fs = sc.free_space
    pos = np.array([[44.5, 45.0], [20.0, 70.5], [30.001, 25.0], [60.0, 35.0], [35.0, 60.0],
                    [70.0, 50.0], [50.5, 40.5]])
    v = np.array([8.0, 10.0, 12.0, 9.0, 7.0, 11.0, 6.0])
    psi = density(sc, 5) + 0.5 * fs.mask
    g = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    r = ref.partition(pos, v, psi)
    e = compare(g, r, ref.mask, sc.side)
    assert e["labels"] >= 0.999, e
    for key in ("H_t", "mass", "centroid", "cost", "marginal", "mean_time"):
        assert e[key] <= 1e-4, (key, e)
    assert e["gradient"] <= 1e-3, e
    assert g.labels[40, 50] == 6   # the robot on a cell centre owns it
    assert (_each_alone(pos, v, psi, fs, ref) <= 1e-5).all()


def test_a_sight_line_through_two_corners_is_blocked():
    # y = x runs through the corners (50, 50) and (60, 60) of the square [50, 60]², across its
    # interior: the cell centred at (60.5, 60.5) is not in sight of a robot at (45, 45).
    sc = scenarios.paper(obstacles=(((50.0, 50.0), (60.0, 50.0), (60.0, 60.0), (50.0, 60.0)),))
    fs = sc.free_space
    psi = np.zeros((100, 100))
    psi[60, 60] = 1.0
    g = geodesic_partition(np.array([[45.0, 45.0]]), [10.0], psi, fs, mean_time=True)
    want = fs.distance(np.array([45.0, 45.0]), np.array([60.5, 60.5]))
    assert want > np.hypot(15.5, 15.5) + 4.0
    assert g.mean_time[0] * 10.0 == pytest.approx(want, rel=1e-6)
    # The same lines from cell centres, with both diagonal squares.
    sc, ref = world("diagonal")
    fs = sc.free_space
    pos = np.array([[45.0, 45.0], [10.5, 10.5], [80.5, 80.5]])
    v = np.array([8.0, 10.0, 12.0])
    assert (_each_alone(pos, v, fs.mask * 1.0, fs, ref) <= 1e-5).all()


@pytest.mark.parametrize("name", ["mixed", "U+obstacle", "random2"])
def test_shortest_paths_only_bend_where_the_kernel_lets_them(name):
    # The kernel drops the corners in sight that a path from the robot cannot bend at (the line
    # from the robot does not graze them): FreeSpace's own shortest paths never do.
    sc, ref = world(name)
    fs = sc.free_space
    rng = np.random.default_rng(3)
    pts = free_points(ref, rng, 60)
    index = {tuple(v): k for k, v in enumerate(fs.vertices)}
    bends = 0
    for p, q in zip(pts[:30], pts[30:]):
        path = fs.shortest_path(p, q)
        if len(path) > 2:
            v = index[tuple(path[1])]
            assert _wraps(p[0], p[1], path[1, 0], path[1, 1], fs.corners[v], _NEAR * sc.side)
            bends += 1
    assert bends > 5


def test_the_kernel_is_deterministic_and_a_pure_function_of_its_inputs():
    sc, ref = world("random1")
    fs = sc.free_space
    pos, v = robots(sc, ref, 6, 17)
    psi = density(sc, 17)
    a = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    other, w = robots(sc, ref, 4, 18)
    geodesic_partition(other, w, psi, fs)   # whatever another call leaves behind
    b = geodesic_partition(pos, v, psi, fs, marginal=True, mean_time=True)
    for key in ("labels", "mass", "centroid", "cost", "marginal", "mean_time", "gradient",
                "adjacency", "neighbors"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)

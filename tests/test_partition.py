"""The partition kernel against the numpy reference, its properties, and its input checks."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tocc_env import partition as part
from tocc_env.partition import partition, partition_batch, partition_numpy

FIELDS = ("mass", "centroid", "cost", "marginal", "mean_time")


def assert_same(a, b, rtol=1e-9):
    """Kernel vs reference: identical labels and pairs, integrals within ``rtol``."""
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.neighbors, b.neighbors)
    np.testing.assert_array_equal(a.adjacency, b.adjacency)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=0, err_msg=name)


def check(positions, speeds, density, side, **kw):
    a = partition(positions, speeds, density, side, marginal=True, mean_time=True, **kw)
    b = partition_numpy(positions, speeds, density, side, marginal=True, mean_time=True, **kw)
    assert_same(a, b)
    return a


def random_case(rng, N, n, side=100.0, lo=0.0, hi=100.0):
    return (rng.uniform(lo, hi, (N, 2)), rng.uniform(5.0, 15.0, N), rng.uniform(0, 1, (n, n)),
            side)


@st.composite
def cases(draw):
    N = draw(st.integers(1, 12))
    n = draw(st.integers(1, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    side = draw(st.sampled_from([1.0, 10.0, 100.0]))
    # Robots may sit outside Q; a lattice of half cells makes exact ties likely.
    if draw(st.booleans()):
        pos = rng.uniform(-0.2 * side, 1.2 * side, (N, 2))
    else:
        pos = rng.integers(-2, 2 * n + 2, (N, 2)) * (side / n / 2)
    speeds = (np.full(N, draw(st.sampled_from([1.0, 8.0, 10.0]))) if draw(st.booleans())
              else rng.uniform(0.5, 20.0, N))
    dens = rng.uniform(0, 1, (n, n)) * (rng.uniform(0, 1, (n, n)) < draw(st.floats(0.1, 1.0)))
    active = rng.uniform(0, 1, N) < 0.8
    active[rng.integers(N)] = True
    return pos, speeds, dens, side, (active if draw(st.booleans()) else None)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_kernel_matches_numpy_reference(case):
    pos, speeds, dens, side, active = case
    check(pos, speeds, dens, side, active=active)


@pytest.mark.parametrize("N, n", [(5, 30), (2, 17), (16, 100), (40, 70), (64, 200), (130, 150)])
def test_flags_off_give_none_and_same_core(N, n):
    # ``marginal`` keeps more candidates per tile; a robot's integrals must not change by a bit
    # (so switching the reward leaves observations and trajectories as they were).
    pos, spd, dens, side = random_case(np.random.default_rng(N * n), N, n)
    a = partition(pos, spd, dens, side)
    b = partition(pos, spd, dens, side, marginal=True, mean_time=True)
    assert a.marginal is None and a.mean_time is None
    for name in ("mass", "centroid", "cost", "labels", "neighbors"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert_same(a, partition_numpy(pos, spd, dens, side))


def test_exact_ties_go_to_the_lowest_index():
    # h = 1: cell centres at k + 0.5. Robots 1 cell either side of the column x = 4.5, equal
    # speeds: that column is an exact tie, which robot 0 (the lower index) must win.
    n = 10
    dens = np.ones((n, n))
    for order in ([0, 1], [1, 0]):
        pos = np.array([[3.5, 4.5], [5.5, 4.5]])[order]
        st_ = check(pos, np.ones(2), dens, float(n))
        assert (st_.labels[:, 4] == 0).all()
    # Four robots symmetric about a cell centre: the centre cell is a 4-way tie.
    pos = np.array([[4.5, 3.5], [3.5, 4.5], [5.5, 4.5], [4.5, 5.5]])
    st_ = check(pos, np.full(4, 2.0), dens, float(n))
    assert st_.labels[4, 4] == 0


@pytest.mark.parametrize("pos, spd", [
    # The first two candidates of every tile tie exactly (coincident, or mirror images about a
    # column of cell centres), and a third wins some cells: the seeding pass of ``marginal``
    # must give the first of the two, with the other as the runner-up, like the one-by-one loop.
    ([[3.5, 4.5], [3.5, 4.5], [8.5, 8.5]], [1.0, 1.0, 1.5]),
    ([[3.5, 4.5], [5.5, 4.5], [4.5, 9.5]], [2.0, 2.0, 2.0]),
    ([[5.5, 4.5], [3.5, 4.5], [4.5, 0.5], [4.5, 0.5]], [1.0, 1.0, 3.0, 3.0]),
    # Squared times that overflow to inf for the first robots: the tie at inf still has an owner.
    ([[1e160, 1e160], [1e160, 1e160], [2.5, 2.5]], [1.0, 1.0, 1.0]),
])
def test_marginal_seeding_pair_keeps_labels_ties_and_runner_up(pos, spd):
    n = 10
    dens = np.random.default_rng(0).uniform(0.5, 1.0, (n, n))
    pos = np.array(pos)
    with np.errstate(over="ignore", invalid="ignore"):
        a = partition(pos, np.array(spd), dens, float(n), marginal=True)
        b = partition_numpy(pos, np.array(spd), dens, float(n), marginal=True)
    plain = partition(pos, np.array(spd), dens, float(n))
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.labels, plain.labels)
    np.testing.assert_array_equal(a.cost, plain.cost)
    np.testing.assert_allclose(a.marginal, b.marginal, rtol=1e-12, atol=0)

def test_coincident_robots_one_owns_nothing():
    rng = np.random.default_rng(2)
    pos = np.array([[30.0, 40.0], [30.0, 40.0], [70.0, 60.0]])
    st_ = check(pos, np.array([10.0, 10.0, 9.0]), rng.uniform(0, 1, (50, 50)), 100.0)
    assert st_.mass[1] == 0.0 and st_.cost[1] == 0.0 and st_.marginal[1] == 0.0
    np.testing.assert_array_equal(st_.centroid[1], pos[1])
    assert not st_.adjacency[1].any()
    assert np.isfinite(st_.centroid).all() and np.isfinite(st_.marginal[[0, 2]]).all()
    # Robot 0's runner-up everywhere in its cell is robot 1, at the same time: marginal 0.
    assert st_.marginal[0] == 0.0


def test_single_robot_owns_everything():
    rng = np.random.default_rng(3)
    dens = rng.uniform(0, 1, (20, 20))
    st_ = check(np.array([[150.0, -20.0]]), np.array([3.0]), dens, 100.0)
    assert (st_.labels == 0).all()
    assert st_.marginal[0] == np.inf
    assert st_.neighbors.shape == (0, 2) and st_.adjacency.shape == (1, 1)
    assert not st_.adjacency[0, 0]
    np.testing.assert_allclose(st_.total_mass, dens.sum() * 25.0, rtol=1e-12)


def test_zero_density_cells_and_robots():
    pos = np.array([[10.0, 10.0], [90.0, 90.0]])
    dens = np.zeros((16, 16))
    dens[:4, :4] = 1.0
    st_ = check(pos, np.ones(2), dens, 100.0)
    assert st_.mass[1] == 0.0
    np.testing.assert_array_equal(st_.centroid[1], pos[1])


def test_inactive_robots_own_nothing_and_equal_their_removal():
    rng = np.random.default_rng(4)
    pos, spd, dens, side = random_case(rng, 7, 48)
    active = np.array([True, False, True, True, False, True, True])
    st_ = check(pos, spd, dens, side, active=active)
    off = ~active
    assert (st_.mass[off] == 0).all() and (st_.cost[off] == 0).all()
    assert (st_.marginal[off] == 0).all() and (st_.mean_time[off] == 0).all()
    np.testing.assert_array_equal(st_.centroid[off], pos[off])
    assert not st_.adjacency[off].any()
    keep = np.flatnonzero(active)
    sub = partition(pos[keep], spd[keep], dens, side, marginal=True)
    np.testing.assert_array_equal(keep[sub.labels], st_.labels)
    np.testing.assert_allclose(st_.mass[keep], sub.mass, rtol=1e-12)
    np.testing.assert_allclose(st_.marginal[keep], sub.marginal, rtol=1e-12)
    np.testing.assert_array_equal(keep[sub.neighbors], st_.neighbors)


def test_sole_active_robot_has_infinite_marginal():
    pos, spd, dens, side = random_case(np.random.default_rng(5), 4, 20)
    active = np.array([False, False, True, False])
    st_ = check(pos, spd, dens, side, active=active)
    assert st_.marginal[2] == np.inf and (st_.marginal[[0, 1, 3]] == 0).all()
    assert (st_.labels == 2).all()


@pytest.mark.parametrize("N, n", [(300, 128), (100, 200), (12, 512), (9, 17)])
def test_pruned_superblock_and_parallel_paths_match_reference(N, n):
    # 300 on 128²: tile pruning; 100 on 200²: superblocks too; 12 on 512²: both cores; 9 on 17²:
    # partial tiles at the edges.
    rng = np.random.default_rng(N + n)
    check(*random_case(rng, N, n, lo=-5.0, hi=105.0))


def test_dominance_pruning_bound_holds_inside_the_rectangle():
    # A tile drops a candidate that another robot beats everywhere in it (part._beats). Where
    # the beaten robot is the faster one, t_i² − t_j² is concave and can peak inside, above
    # every corner (a few of these draws do): sample each rectangle densely, with the peak itself.
    rng = np.random.default_rng(7)
    hits = {True: 0, False: 0}
    for _ in range(4000):
        x0, y0 = rng.uniform(0, 100, 2)
        x1, y1 = np.array([x0, y0]) + rng.uniform(0.5, 30, 2)
        px, py = rng.uniform(-20, 120, (2, 2))
        w = 1 / rng.uniform(1, 20, 2) ** 2
        if not part._beats(0, part._worst(0, px, py, w, x0, x1, y0, y1), 1,
                           part._worst(1, px, py, w, x0, x1, y0, y1), px, py, w, x0, x1, y0, y1):
            continue
        hits[bool(w[1] > w[0])] += 1
        xs, ys = np.linspace(x0, x1, 41), np.linspace(y0, y1, 41)
        if w[0] != w[1]:
            xs = np.append(xs, np.clip((w[0] * px[0] - w[1] * px[1]) / (w[0] - w[1]), x0, x1))
            ys = np.append(ys, np.clip((w[0] * py[0] - w[1] * py[1]) / (w[0] - w[1]), y0, y1))
        qx, qy = np.meshgrid(xs, ys)
        ti = ((qx - px[0]) ** 2 + (qy - py[0]) ** 2) * w[0]
        tj = ((qx - px[1]) ** 2 + (qy - py[1]) ** 2) * w[1]
        assert (ti < tj).all()
    assert hits[True] > 500 and hits[False] > 100


def test_robots_far_outside_and_clustered():
    rng = np.random.default_rng(6)
    pos = np.concatenate([rng.normal(50, 0.5, (20, 2)), [[1e4, -1e4], [-300.0, 50.0]]])
    spd = rng.uniform(1, 20, len(pos))
    check(pos, spd, rng.uniform(0, 1, (70, 70)), 100.0)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_serial_and_parallel_paths_are_bit_identical(dtype):
    for N, n in [(4, 100), (64, 150), (130, 260)]:
        rng = np.random.default_rng(N)
        pos, spd, dens, side, act = part._coerce(*random_case(rng, N, n), None, False)
        coords = part._tile_coords(n, side / n, dtype)
        for flags in ((False, False), (True, True)):
            la, lb, lc = (np.empty((n, n), dtype=np.int32) for _ in range(3))
            a = part._core_serial(pos, spd, dens, side / n, *coords, act, *flags, True, la, True)
            b = part._core_parallel(pos, spd, dens, side / n, *coords, act, *flags, True, lb, True)
            # Without the density check (CoverageSim's own ψ): the same bits.
            c = part._core_serial(pos, spd, dens, side / n, *coords, act, *flags, True, lc, False)
            assert la.tobytes() == lb.tobytes() == lc.tobytes(), (N, n, flags)
            for x, y, z in zip(a, b, c):
                assert (np.asarray(x).tobytes() == np.asarray(y).tobytes()
                        == np.asarray(z).tobytes()), (N, n, flags)
    assert part._uses_parallel(512) == (numba.get_num_threads() > 1)
    assert not part._uses_parallel(400)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_batch_equals_a_loop_of_partition(precision):
    rng = np.random.default_rng(7)
    B, N, n = 5, 6, 40
    pos = rng.uniform(0, 100, (B, N, 2))
    spd = rng.uniform(5, 15, (B, N))
    dens = rng.uniform(0, 1, (B, n, n))
    active = rng.uniform(0, 1, (B, N)) < 0.7
    active[:, 0] = True
    for act in (None, active):
        for want_labels in (False, True):
            out = partition_batch(pos, spd, dens, 100.0, active=act, marginal=True,
                                  precision=precision, labels=want_labels)
            assert out.mass.shape == (B, N) and out.adjacency.shape == (B, N, N)
            assert (out.labels is None) == (not want_labels)
            for b in range(B):
                ref = partition(pos[b], spd[b], dens[b], 100.0, marginal=True,
                                active=None if act is None else act[b], precision=precision)
                for name in ("mass", "centroid", "cost", "adjacency", "marginal"):
                    assert getattr(out, name)[b].tobytes() == getattr(ref, name).tobytes(), name
                if want_labels:
                    assert out.labels[b].tobytes() == ref.labels.tobytes()
            np.testing.assert_allclose(out.time_cost, out.cost.sum(1))
    assert partition_batch(pos, spd, dens, 100.0).marginal is None


def test_batch_labels_match_partition_on_pruned_and_parallel_sized_grids():
    # 70 robots prune per superblock; 512² is a grid partition() runs on both cores.
    rng = np.random.default_rng(11)
    for B, N, n in [(3, 70, 150), (2, 5, 512)]:
        pos = rng.uniform(-5, 105, (B, N, 2))
        spd = rng.uniform(5, 15, (B, N))
        dens = rng.uniform(0, 1, (B, n, n))
        out = partition_batch(pos, spd, dens, 100.0, labels=True)
        assert out.labels.dtype == np.int32 and out.labels.shape == (B, n, n)
        assert out.labels.flags.c_contiguous
        for b in range(B):
            ref = partition(pos[b], spd[b], dens[b], 100.0)
            assert out.labels[b].tobytes() == ref.labels.tobytes()


# ---- properties ---------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(st.integers(1, 20), st.integers(2, 60), st.integers(0, 2**32 - 1))
def test_partition_properties(N, n, seed):
    rng = np.random.default_rng(seed)
    pos, spd, dens, side = random_case(rng, N, n)
    st_ = partition(pos, spd, dens, side, marginal=True)
    dA = (side / n) ** 2
    assert st_.labels.dtype == np.int32 and st_.labels.shape == (n, n)
    assert ((st_.labels >= 0) & (st_.labels < N)).all()
    np.testing.assert_allclose(st_.total_mass, dens.sum() * dA, rtol=1e-12)
    owned = np.bincount(st_.labels.ravel(), minlength=N) > 0
    assert (st_.mass[~owned] == 0).all()
    assert st_.time_cost >= 0 and (st_.cost >= 0).all()
    assert (st_.marginal >= 0).all()
    adj = st_.adjacency
    assert adj.dtype == bool and (adj == adj.T).all() and not adj.diagonal().any()
    nb = st_.neighbors
    assert nb.dtype == np.int64 and (nb[:, 0] < nb[:, 1]).all()
    assert (np.lexsort(nb.T[::-1]) == np.arange(len(nb))).all()
    np.testing.assert_array_equal(np.argwhere(np.triu(adj)), nb)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 15), st.integers(2, 50), st.integers(0, 2**32 - 1),
       st.sampled_from([0.5, 1.0, 2.0, 8.0]))
def test_equal_speeds_give_the_ordinary_voronoi_partition(N, n, seed, v):
    # A power-of-two speed scales every squared distance exactly, so the order is untouched.
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-10, 110, (N, 2))
    c = (np.arange(n) + 0.5) * (100.0 / n)
    qx, qy = np.meshgrid(c, c)
    d2 = (qx[None] - pos[:, 0, None, None]) ** 2 + (qy[None] - pos[:, 1, None, None]) ** 2
    labels = partition(pos, np.full(N, v), np.ones((n, n)), 100.0).labels
    np.testing.assert_array_equal(labels, d2.argmin(axis=0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_marginal_is_the_cost_of_removing_the_robot(seed):
    rng = np.random.default_rng(seed)
    N = 6
    pos, spd, dens, side = random_case(rng, N, 64)
    st_ = partition(pos, spd, dens, side, marginal=True)
    for i in range(N):
        mask = np.ones(N, bool)
        mask[i] = False
        without = partition(pos, spd, dens, side, active=mask).time_cost
        # A difference of two sums: compare relative to their size (it cancels).
        assert abs((without - st_.time_cost) - st_.marginal[i]) <= 1e-9 * without


def test_mean_time_is_integral_of_time():
    rng = np.random.default_rng(8)
    pos, spd, dens, side = random_case(rng, 5, 40)
    st_ = partition(pos, spd, dens, side, mean_time=True)
    # Jensen: (∫ t ψ)² ≤ ∫ t² ψ · ∫ ψ, per cell.
    assert (st_.mean_time ** 2 <= st_.cost * st_.mass * (1 + 1e-12)).all()
    assert (st_.mean_time >= 0).all()


def test_repeated_calls_are_identical_and_inputs_untouched():
    rng = np.random.default_rng(9)
    pos, spd, dens, side = random_case(rng, 70, 150)
    copies = pos.copy(), spd.copy(), dens.copy()
    a = partition(pos, spd, dens, side, marginal=True)
    b = partition(pos, spd, dens, side, marginal=True)
    for name in FIELDS[:4] + ("labels", "neighbors", "adjacency"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    for x, y in zip(copies, (pos, spd, dens)):
        np.testing.assert_array_equal(x, y)


def test_accepts_lists_float32_and_non_contiguous_input():
    rng = np.random.default_rng(10)
    pos, spd, dens, side = random_case(rng, 3, 20)
    spd32 = spd.astype(np.float32)
    ref = partition(pos, spd32.astype(np.float64), dens, side)
    big = np.zeros((20, 40))
    big[:, ::2] = dens
    other = partition(pos.tolist(), spd32, big[:, ::2], side)
    np.testing.assert_array_equal(ref.labels, other.labels)
    np.testing.assert_array_equal(ref.mass, other.mass)
    frozen = dens.copy()
    frozen.setflags(write=False)
    np.testing.assert_array_equal(ref.cost, partition(pos, spd32, frozen, side).cost)
    # No extra specialisation compiled (float32 labelling, argument 5, is one of its own).
    f64 = [sig for sig in part._core_serial.signatures if sig[5].dtype == numba.float64]
    assert len(f64) == 1


# ---- float32 labelling --------------------------------------------------------------------------
U = 2.0**-24   # float32 unit roundoff
TOL = 2.0**-20  # partition's documented label tolerance, in units of (t_best + side / v)


def exact_times(pos, spd, n, side, active):
    """(N, G) float64 squared times of every robot to every cell, as the reference computes them
    (inf for inactive robots)."""
    c = (np.arange(n, dtype=np.float64) + 0.5) * (side / n)
    qx = np.tile(c, n)
    qy = np.repeat(c, n)
    px = pos[:, 0][:, None]
    py = pos[:, 1][:, None]
    t2 = ((qx - px) * (qx - px) + (qy - py) * (qy - py)) * (1.0 / (spd * spd))[:, None]
    if active is not None:
        t2[~active] = np.inf
    return t2, qx, qy


def adjacency_of(labels, N):
    a = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()])
    b = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()])
    adj = np.zeros((N, N), dtype=bool)
    adj[a[a != b], b[a != b]] = True
    return adj | adj.T


def sq_err(t, s):
    """The documented bound on a float32 squared time's error: 2⁻²¹·(t² + s·t) + 2⁻⁴⁴·s²."""
    return 8 * U * (t * t + s * t) + 16 * U * U * s * s


def check32(pos, spd, dens, side, active=None):
    """float32 against the exact (float64) partition: labels within the documented tolerance,
    integrals within their documented bounds. Returns the number of cells whose label differs."""
    pos, spd, dens = (np.asarray(x, dtype=np.float64) for x in (pos, spd, dens))
    a = partition(pos, spd, dens, side, active=active, marginal=True, mean_time=True,
                  precision="float32")
    ref = partition_numpy(pos, spd, dens, side, active=active, marginal=True, mean_time=True)
    N, n = len(spd), dens.shape[0]
    t2, qx, qy = exact_times(pos, spd, n, side, active)
    t = np.sqrt(t2)
    cells = np.arange(n * n)
    lab, best = a.labels.ravel(), ref.labels.ravel()
    assert active is None or active[lab].all()
    # Labels: where float32 differs, the label's exact time is within the tolerance of the best.
    t_lab, t_best = t[lab, cells], t[best, cells]
    slack = TOL * (t_best + side / np.minimum(spd[lab], spd[best]))
    assert (t_lab - t_best <= slack).all(), np.max((t_lab - t_best) / slack)
    flips = int((lab != best).sum())
    # Integrals: float64 sums over the float32 labels.
    dA = (side / n) ** 2
    psi = dens.ravel()
    s_lab = side / spd[lab]
    mass = np.bincount(lab, weights=psi, minlength=N) * dA
    np.testing.assert_allclose(a.mass, mass, rtol=1e-12, atol=0)
    cen = pos.copy()
    has = mass > 0
    cen[has, 0] = np.bincount(lab, weights=psi * qx, minlength=N)[has] * dA / mass[has]
    cen[has, 1] = np.bincount(lab, weights=psi * qy, minlength=N)[has] * dA / mass[has]
    np.testing.assert_allclose(a.centroid, cen, rtol=1e-12, atol=1e-12 * side)
    t2_lab = t2[lab, cells]
    cost = np.bincount(lab, weights=psi * t2_lab, minlength=N) * dA
    bound = np.bincount(lab, weights=psi * sq_err(t_lab, s_lab), minlength=N) * dA
    assert (np.abs(a.cost - cost) <= bound + 1e-12 * cost).all()
    mt = np.bincount(lab, weights=psi * t_lab, minlength=N) * dA
    bound = np.bincount(lab, weights=psi * 8 * U * (t_lab + 2 * s_lab), minlength=N) * dA
    assert (np.abs(a.mean_time - mt) <= bound + 1e-12 * mt).all()
    act = np.ones(N, bool) if active is None else active
    s_max = side / spd[act].min()
    if act.sum() > 1:
        # The runner-up: min over the other robots; float32 may pick another within tolerance.
        others = t2.copy()
        others[lab, cells] = np.inf
        t_2 = np.sqrt(others.min(axis=0))
        t_2 = t_2 + TOL * (t_2 + s_max)
        marg = np.bincount(lab, weights=psi * (others.min(axis=0) - t2_lab), minlength=N) * dA
        err = sq_err(t_2, s_max) + sq_err(t_lab, s_lab)
        bound = np.bincount(lab, weights=psi * err, minlength=N) * dA
        assert (np.abs(a.marginal - marg) <= bound + 1e-12 * (marg + cost)).all()
    # The total time cost, against float64's own, whichever cells flipped.
    H, T, M = ref.time_cost, ref.mean_time.sum(), ref.total_mass
    assert abs(a.time_cost - H) <= TOL * (H + s_max * T + U * s_max**2 * M) + 1e-12 * H
    np.testing.assert_array_equal(a.adjacency, adjacency_of(a.labels, N))
    np.testing.assert_array_equal(a.neighbors, np.argwhere(np.triu(a.adjacency)))
    return flips


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_float32_labels_within_tolerance_of_exact(case):
    pos, speeds, dens, side, active = case
    check32(pos, speeds, dens, side, active=active)


@pytest.mark.parametrize("side", [1e-3, 1.0, 100.0, 1e5])
def test_float32_exact_ties_symmetric_about_cell_centres(side):
    # Equal speeds, robots a whole number of cells either side of cell centres: many cells are
    # exact float64 ties, which float32 rounding may resolve either way within the tolerance.
    n = 40
    h = side / n
    rng = np.random.default_rng(12)
    k = rng.integers(0, n, (12, 2))
    d = rng.integers(1, 6, (12, 1)) * np.array([[1, 0]]) * rng.choice([-1, 1], (12, 1))
    pos = np.concatenate([(k + 0.5 + d) * h, (k + 0.5 - d) * h])
    for v in (1.0, 7.0):
        check32(pos, np.full(len(pos), v), rng.uniform(0, 1, (n, n)), side)


def test_float32_coincident_robots_tie_to_the_lower_index():
    rng = np.random.default_rng(13)
    pos = np.array([[30.0, 40.0], [30.0, 40.0], [70.3, 60.1], [70.3, 60.1], [10.0, 90.0]])
    spd = np.array([10.0, 10.0, 9.0, 9.0, 12.0])
    dens = rng.uniform(0, 1, (50, 50))
    check32(pos, spd, dens, 100.0)
    # Coincident robots round to the same float32 values: exact ties, to the lower index.
    st_ = partition(pos, spd, dens, 100.0, marginal=True, precision="float32")
    assert st_.mass[1] == 0.0 and st_.mass[3] == 0.0
    assert st_.marginal[0] == 0.0 and st_.marginal[2] == 0.0


def test_float32_near_ties_flip_only_within_tolerance():
    # Pairs of robots from 1e-8 to 1e-4 of the side apart, around float32's resolution of their
    # coordinates, speeds 1e-7 apart: labels do flip between the two, so the tolerance check is
    # not vacuous.
    rng = np.random.default_rng(14)
    base = rng.uniform(0, 100, (24, 2))
    sep = 100.0 * 10.0 ** rng.uniform(-8, -4, (24, 1))
    pos = np.concatenate([base, base + sep * rng.normal(0, 1, base.shape)])
    spd = np.concatenate([np.full(24, 10.0), 10.0 * (1 + rng.normal(0, 1e-7, 24))])
    flips = check32(pos, spd, rng.uniform(0, 1, (96, 96)), 100.0)
    assert flips > 0


def test_float32_robots_far_outside_at_cell_centres_and_extreme_speeds():
    rng = np.random.default_rng(15)
    n = 64
    c = (np.arange(n) + 0.5) * (100.0 / n)
    far = np.array([[1e4, -1e4], [-3e5, 50.0], [1e6, 1e6 + 1.0], [50.0, 2e3]])
    centres = np.stack([c[rng.integers(0, n, 6)], c[rng.integers(0, n, 6)]], axis=1)
    pos = np.concatenate([far, centres])
    spd = np.concatenate([[1e3, 5e4, 1e5, 2.0], rng.uniform(1e-3, 1e3, 6)])
    check32(pos, spd, rng.uniform(0, 1, (n, n)), 100.0)
    # Only far robots: the best times are large, the tolerance relative.
    check32(far, np.array([1.0, 1.0, 3.0, 1e-2]), rng.uniform(0, 1, (n, n)), 100.0)


@pytest.mark.parametrize("N, n, spread", [(300, 128, 0.0), (300, 128, 2.0), (100, 200, 0.0),
                                          (12, 512, 0.0)])
def test_float32_pruned_and_parallel_paths(N, n, spread):
    # 300 on 128²: tile pruning; 100 on 200²: superblocks; 12 on 512²: both cores. A spread of 2
    # clusters the robots around the centre (many near-equal times).
    rng = np.random.default_rng(N + n)
    pos, spd, dens, side = random_case(rng, N, n, lo=-5.0, hi=105.0)
    if spread:
        pos = rng.normal(50.0, spread, (N, 2))
    active = rng.uniform(0, 1, N) < 0.9
    active[0] = True
    check32(pos, spd, dens, side)
    check32(pos, spd, dens, side, active=active)


def test_float32_default_is_float64_and_matches_it_here():
    rng = np.random.default_rng(16)
    pos, spd, dens, side = random_case(rng, 20, 80)
    a = partition(pos, spd, dens, side, marginal=True, mean_time=True)
    b = partition(pos, spd, dens, side, marginal=True, mean_time=True, precision="float64")
    c = partition(pos, spd, dens, side, marginal=True, mean_time=True, precision="float32")
    for name in FIELDS + ("labels", "neighbors", "adjacency"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    # A generic scene: no label flips, and integrals to about 1e-5 relative (side/v terms).
    np.testing.assert_array_equal(a.labels, c.labels)
    for name in ("mass", "centroid"):
        np.testing.assert_allclose(getattr(c, name), getattr(a, name), rtol=1e-12)
    for name in ("cost", "mean_time", "marginal"):
        np.testing.assert_allclose(getattr(c, name), getattr(a, name), rtol=1e-5)


# ---- input checks -------------------------------------------------------------------------------
GOOD = (np.array([[10.0, 10.0], [60.0, 70.0]]), np.array([8.0, 12.0]), np.ones((10, 10)), 100.0)


def _with(index, value):
    args = list(GOOD)
    args[index] = value
    return args


BAD = [
    (_with(0, np.array([[10.0, np.nan], [60.0, 70.0]])), "positions"),
    (_with(0, np.array([[10.0, np.inf], [60.0, 70.0]])), "positions"),
    (_with(0, np.zeros((2, 3))), "positions"),
    (_with(0, np.zeros((0, 2))), "positions"),
    (_with(0, np.zeros(4)), "positions"),
    (_with(1, np.array([8.0, -1.0])), "speeds"),
    (_with(1, np.array([8.0, 0.0])), "speeds"),
    (_with(1, np.array([8.0, np.nan])), "speeds"),
    (_with(1, np.array([8.0, np.inf])), "speeds"),
    (_with(1, np.array([8.0, 1e-200])), "speeds"),
    (_with(1, np.array([8.0, 9.0, 10.0])), "speeds"),
    (_with(2, -np.ones((10, 10))), "density"),
    (_with(2, np.full((10, 10), np.nan)), "density"),
    (_with(2, np.full((10, 10), np.inf)), "density"),
    (_with(2, np.ones((10, 11))), "density"),
    (_with(2, np.ones(10)), "density"),
    (_with(2, np.ones((0, 0))), "density"),
    (_with(3, 0.0), "side"),
    (_with(3, np.nan), "side"),
    (_with(3, "wide"), "side"),
]


@pytest.mark.parametrize("fn", [partition, partition_numpy])
@pytest.mark.parametrize("args, name", BAD)
def test_bad_input_raises_naming_the_argument(fn, args, name):
    with pytest.raises(ValueError, match=name):
        fn(*args)


@pytest.mark.parametrize("fn", [partition, partition_numpy])
@pytest.mark.parametrize("active", [np.array([False, False]), np.array([1, 1]),
                                    np.array([True, True, True])])
def test_bad_active_raises(fn, active):
    with pytest.raises(ValueError, match="active"):
        fn(*GOOD, active=active)


def test_one_negative_density_value_is_caught():
    dens = np.ones((40, 40))
    dens[37, 2] = -1e-300
    with pytest.raises(ValueError, match="density"):
        partition(GOOD[0], GOOD[1], dens, 100.0)


def test_batch_errors_name_the_env():
    pos = np.stack([GOOD[0], GOOD[0]])
    spd = np.stack([GOOD[1], GOOD[1]])
    dens = np.stack([GOOD[2], GOOD[2]])
    spd[1, 0] = -1.0
    with pytest.raises(ValueError, match=r"speeds\[1\]"):
        partition_batch(pos, spd, dens, 100.0)
    dens[0, 3, 3] = np.nan
    with pytest.raises(ValueError, match=r"densities\[0\]"):
        partition_batch(pos, spd, dens, 100.0)
    with pytest.raises(ValueError, match="speeds"):
        partition_batch(pos, spd[:, 0], dens, 100.0)
    with pytest.raises(ValueError, match="densities"):
        partition_batch(pos, spd, dens[:1], 100.0)


@pytest.mark.parametrize("bad", ["float16", "FLOAT32", "double", None, 32, np.float32])
def test_bad_precision_raises(bad):
    with pytest.raises(ValueError, match="precision must be 'float64' or 'float32'"):
        partition(*GOOD, precision=bad)
    batch = [np.stack([x, x]) for x in GOOD[:3]]
    with pytest.raises(ValueError, match="precision"):
        partition_batch(*batch, 100.0, precision=bad)


@pytest.mark.parametrize("speed", [1e-25, 1e-20, 1e19, 1e30])
def test_float32_speeds_whose_inverse_square_is_not_a_normal_float32_raise(speed):
    spd = np.array([8.0, speed])
    partition(GOOD[0], spd, GOOD[2], 100.0)  # float64 takes them
    with pytest.raises(ValueError, match="speeds.*float32"):
        partition(GOOD[0], spd, GOOD[2], 100.0, precision="float32")
    pos = np.stack([GOOD[0], GOOD[0]])
    dens = np.stack([GOOD[2], GOOD[2]])
    with pytest.raises(ValueError, match=r"speeds\[1\].*float32"):
        partition_batch(pos, np.stack([GOOD[1], spd]), dens, 100.0, precision="float32")


def test_float32_speed_range_edges_are_accepted():
    for speed in (5.5e-20, 9.2e18):
        st_ = partition(GOOD[0], np.array([8.0, speed]), GOOD[2], 100.0, precision="float32")
        assert np.isfinite(st_.mass).all()
    # Past ~1e154 float64 itself rounds 1/v² to 0 (time 0 everywhere); float32 agrees exactly.
    spd = np.array([8.0, 1e200])
    a = partition(GOOD[0], spd, GOOD[2], 100.0)
    b = partition(GOOD[0], spd, GOOD[2], 100.0, precision="float32")
    np.testing.assert_array_equal(a.labels, b.labels)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 10), st.integers(2, 40), st.integers(1, 3), st.integers(0, 2**32 - 1))
def test_lloyd_batch_only_lowers_the_time_cost(N, n, B, seed):
    """Each step of the generalized Lloyd map lowers H_t on the grid or leaves it, for every team
    of the batch, and the batch is the teams stepped one at a time."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 100.0, (B, N, 2))
    speeds = rng.uniform(5.0, 15.0, (B, N))
    dens = rng.uniform(0, 1, (B, n, n)) * (rng.uniform(0, 1, (B, n, n)) < 0.5)
    before = partition_batch(x, speeds, dens, 100.0).time_cost
    for _ in range(4):
        x_next = part.lloyd_batch(x, speeds, dens, 100.0, 1)
        after = partition_batch(x_next, speeds, dens, 100.0).time_cost
        assert np.all(after <= before * (1 + 1e-12) + 1e-12)
        x, before = x_next, after
    for b in range(B):
        one = part.lloyd_batch(x[b:b + 1], speeds[b:b + 1], dens[b:b + 1], 100.0, 3)
        np.testing.assert_array_equal(one[0], part.lloyd_batch(x, speeds, dens, 100.0, 3)[b])


def test_lloyd_batch_refuses_a_bad_iteration_count_and_copies_at_zero():
    x = np.array([[[10.0, 20.0], [70.0, 60.0]]])
    args = (np.array([[1.0, 2.0]]), np.ones((1, 8, 8)), 100.0)
    out = part.lloyd_batch(x, *args, 0)
    np.testing.assert_array_equal(out, x)
    assert out is not x
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="iterations"):
            part.lloyd_batch(x, *args, bad)

"""Range-limited cells against a plain numpy reference, their locality, and the input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tocc_env import sensing
from tocc_env.partition import partition
from tocc_env.sensing import LimitedCells, _limited_core, limited_cells, limited_mask

FIELDS = ("mass", "centroid", "cost", "disk_mass", "adjacency", "heard")


def reference(positions, speeds, density, side, rs, rc, active=None):
    """The definitions, broadcast over the whole grid: (LimitedCells, (N, n, n) masks of L_i)."""
    pos = np.asarray(positions, dtype=float)
    spd = np.asarray(speeds, dtype=float)
    N, n = len(pos), density.shape[0]
    h = side / n
    act = np.ones(N, bool) if active is None else np.asarray(active)
    rs = math.inf if rs is None else rs
    rc = math.inf if rc is None else rc
    c = (np.arange(n, dtype=np.float64) + 0.5) * h
    qx, qy = c[None, None, :], c[None, :, None]
    px, py = pos[:, 0, None, None], pos[:, 1, None, None]
    d2 = (qx - px) * (qx - px) + (qy - py) * (qy - py)                     # (N, n, n)
    t2 = d2 * (1.0 / (spd * spd))[:, None, None]
    dx = pos[None, :, 0] - pos[:, None, 0]                                  # [i, j] = x_j − x_i
    dy = pos[None, :, 1] - pos[:, None, 1]
    heard = act[:, None] & act[None, :] & (dx * dx + dy * dy <= rc * rc) & ~np.eye(N, dtype=bool)
    mass, cost, disk_mass = np.zeros(N), np.zeros(N), np.zeros(N)
    centroid = pos.copy()
    adjacency = np.zeros((N, N), bool)
    masks = np.zeros((N, n, n), bool)
    for i in np.flatnonzero(act):
        group = np.flatnonzero(heard[i] | (np.arange(N) == i))              # sorted: ties to lowest
        owner = group[np.argmin(t2[group], axis=0)]
        disk = d2[i] <= rs * rs
        own = disk & (owner == i)
        masks[i] = own
        m = density[own].sum()
        mass[i] = m * h * h
        cost[i] = (density * t2[i])[own].sum() * h * h
        disk_mass[i] = density[disk].sum() * h * h
        if m > 0:
            centroid[i] = ((density * qx[0])[own].sum() / m, (density * qy[0])[own].sum() / m)
        other = np.where(disk & (owner != i), owner, -1)
        for a, b in ((own[:, :-1], other[:, 1:]), (own[:, 1:], other[:, :-1]),
                     (own[:-1, :], other[1:, :]), (own[1:, :], other[:-1, :])):
            hit = b[a]
            adjacency[i, hit[hit >= 0]] = True
    return LimitedCells(mass, centroid, cost, disk_mass, adjacency, heard), masks


def assert_matches(got, want, rtol=1e-12):
    np.testing.assert_array_equal(got.heard, want.heard)
    np.testing.assert_array_equal(got.adjacency, want.adjacency)
    for name in ("mass", "centroid", "cost", "disk_mass"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=rtol, atol=0,
                                   err_msg=name)


def robot_view(cells, i):
    """Everything robot i's outputs hold, as bytes (so ±0 and NaN payloads count as changes)."""
    return tuple(np.ascontiguousarray(getattr(cells, f)[i]).tobytes() for f in FIELDS)


RADII = st.one_of(st.sampled_from([0.0, math.inf, None]), st.floats(0.0, 150.0),
                  st.integers(0, 40).map(lambda k: k * 2.5))   # lattice radii: ties on the edge


@st.composite
def cases(draw):
    N = draw(st.integers(1, 16))
    n = draw(st.integers(1, 48))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    side = draw(st.sampled_from([1.0, 10.0, 100.0]))
    # Robots may sit outside Q; a lattice of half cells makes exact ties (times and ranges) likely.
    if draw(st.booleans()):
        pos = rng.uniform(-0.2 * side, 1.2 * side, (N, 2))
    else:
        pos = rng.integers(-2, 2 * n + 2, (N, 2)) * (side / n / 2)
    kind = draw(st.sampled_from(["equal", "mixed", "extreme"]))
    if kind == "equal":
        speeds = np.full(N, draw(st.sampled_from([1.0, 8.0])))
    elif kind == "mixed":
        speeds = rng.uniform(0.5, 20.0, N)
    else:
        # Very slow robots own islands inside fast robots' cells: cells with holes, rows of a
        # cell in several runs.
        speeds = np.where(rng.uniform(0, 1, N) < 0.4, rng.uniform(0.2, 1.0, N), 10.0)
    dens = rng.uniform(0, 1, (n, n)) * (rng.uniform(0, 1, (n, n)) < draw(st.floats(0.1, 1.0)))
    scale = side / 100.0
    rs = draw(RADII)
    rc = draw(RADII)
    rs = rs * scale if rs is not None else None
    rc = rc * scale if rc is not None else None
    active = rng.uniform(0, 1, N) < 0.8 if draw(st.booleans()) else None
    return pos, speeds, dens, side, rs, rc, active


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_matches_reference(case):
    pos, spd, dens, side, rs, rc, active = case
    got = limited_cells(pos, spd, dens, side, rs, rc, active)
    want, masks = reference(pos, spd, dens, side, rs, rc, active)
    assert_matches(got, want)
    for i in range(len(pos)):
        np.testing.assert_array_equal(
            limited_mask(pos, spd, dens.shape, side, rs, rc, i, active), masks[i])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases(), st.data())
def test_far_robot_changes_nothing(case, data):
    """Moving (and re-speeding, failing) a robot that i does not hear, keeping it out of range,
    leaves every output of i bit-identical."""
    pos, spd, dens, side, rs, rc, active = case
    N = len(pos)
    rc = 0.3 * side if rc is None or rc == math.inf else rc
    i = data.draw(st.integers(0, N - 1))
    before = limited_cells(pos, spd, dens, side, rs, rc, active)
    far = [j for j in range(N) if j != i and not before.heard[i, j]]
    if not far:
        return
    j = data.draw(st.sampled_from(far))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    for _ in range(20):
        new = rng.uniform(-0.5 * side, 1.5 * side, 2)
        d = new - pos[i]
        if d @ d > rc * rc * (1 + 1e-9):
            break
    else:
        return
    pos2, spd2 = pos.copy(), spd.copy()
    pos2[j] = new
    spd2[j] = rng.uniform(0.5, 20.0)
    act2 = None if active is None else active.copy()
    if act2 is not None and data.draw(st.booleans()):
        act2[j] = not act2[j]
    after = limited_cells(pos2, spd2, dens, side, rs, rc, act2)
    assert robot_view(after, i) == robot_view(before, i)
    assert not after.heard[i, j]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases(), st.data())
def test_density_outside_disk_changes_nothing(case, data):
    pos, spd, dens, side, rs, rc, active = case
    rs = 0.2 * side if rs is None or rs == math.inf else rs
    N, n = len(pos), dens.shape[0]
    i = data.draw(st.integers(0, N - 1))
    before = limited_cells(pos, spd, dens, side, rs, rc, active)
    c = (np.arange(n) + 0.5) * (side / n)
    dx, dy = c[None, :] - pos[i, 0], c[:, None] - pos[i, 1]
    outside = dx * dx + dy * dy > rs * rs
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    dens2 = np.where(outside, rng.uniform(0, 50, (n, n)), dens)
    after = limited_cells(pos, spd, dens2, side, rs, rc, active)
    assert robot_view(after, i) == robot_view(before, i)


def random_case(rng, N, n, side=100.0):
    return rng.uniform(0, side, (N, 2)), rng.uniform(5.0, 15.0, N), rng.uniform(0, 1, (n, n))


@pytest.mark.parametrize("N,n", [(1, 7), (4, 100), (13, 64), (40, 50)])
def test_unlimited_is_the_partition(N, n):
    rng = np.random.default_rng(N * 1000 + n)
    pos, spd, dens = random_case(rng, N, n)
    for rs, rc in ((math.inf, math.inf), (None, None)):
        got = limited_cells(pos, spd, dens, 100.0, rs, rc)
        want = partition(pos, spd, dens, 100.0)
        np.testing.assert_allclose(got.mass, want.mass, rtol=1e-12, atol=0)
        np.testing.assert_allclose(got.centroid, want.centroid, rtol=1e-12, atol=0)
        np.testing.assert_allclose(got.cost, want.cost, rtol=1e-12, atol=0)
        np.testing.assert_allclose(got.disk_mass, dens.sum() * (100.0 / n) ** 2, rtol=1e-12)
        np.testing.assert_array_equal(got.adjacency, want.adjacency)
        np.testing.assert_array_equal(got.heard, ~np.eye(N, dtype=bool))
        for i in range(N):
            np.testing.assert_array_equal(limited_mask(pos, spd, n, 100.0, rs, rc, i),
                                          want.labels == i)


def test_unlimited_comm_is_partition_within_disk():
    rng = np.random.default_rng(5)
    pos, spd, dens = random_case(rng, 9, 80)
    labels = partition(pos, spd, dens, 100.0).labels
    c = (np.arange(80) + 0.5) * 1.25
    for i in range(9):
        dx, dy = c[None, :] - pos[i, 0], c[:, None] - pos[i, 1]
        disk = dx * dx + dy * dy <= 20.0 * 20.0
        mask = limited_mask(pos, spd, (80, 80), 100.0, 20.0, math.inf, i)
        np.testing.assert_array_equal(mask, disk & (labels == i))


def test_inactive_robots_are_absent():
    """An inactive robot has zeros, no neighbours, hears and is heard by no one, and the others'
    outputs are those of a team without it."""
    rng = np.random.default_rng(11)
    pos, spd, dens = random_case(rng, 8, 60)
    pos[3] = pos[0] + 1.0          # a failed robot right beside robot 0
    active = np.ones(8, bool)
    active[[3, 6]] = False
    got = limited_cells(pos, spd, dens, 100.0, 25.0, 40.0, active)
    for k in (3, 6):
        assert got.mass[k] == got.cost[k] == got.disk_mass[k] == 0.0
        np.testing.assert_array_equal(got.centroid[k], pos[k])
        assert not got.adjacency[k].any() and not got.adjacency[:, k].any()
        assert not got.heard[k].any() and not got.heard[:, k].any()
    keep = np.flatnonzero(active)
    alone = limited_cells(pos[keep], spd[keep], dens, 100.0, 25.0, 40.0)
    for name in ("mass", "centroid", "cost", "disk_mass"):
        np.testing.assert_array_equal(getattr(got, name)[keep], getattr(alone, name))
    np.testing.assert_array_equal(got.adjacency[np.ix_(keep, keep)], alone.adjacency)
    np.testing.assert_array_equal(got.heard[np.ix_(keep, keep)], alone.heard)
    assert not limited_mask(pos, spd, 60, 100.0, 25.0, 40.0, 3, active).any()
    none = limited_cells(pos, spd, dens, 100.0, 25.0, 40.0, np.zeros(8, bool))
    assert not none.mass.any() and not none.heard.any()


def test_hand_case():
    """Two equal robots 20 m apart on a 10² grid of 1 m cells, sensing 4.5 m, comm 25 m."""
    pos = np.array([[4.5, 4.5], [4.5, 24.5]])   # on cell centres; robot 1 off the grid
    dens = np.ones((10, 10))
    got = limited_cells(pos, np.ones(2), dens, 10.0, 4.5, 25.0)
    # Robot 0's disk: the cells within 4.5 m of a centre, none owned by robot 1 (nearer row 14).
    c = np.arange(10) + 0.5
    disk = (c[None, :] - 4.5) ** 2 + (c[:, None] - 4.5) ** 2 <= 4.5**2
    assert got.mass[0] == got.disk_mass[0] == disk.sum()
    np.testing.assert_allclose(got.centroid[0], [4.5, 4.5])
    assert got.heard[0, 1] and got.heard[1, 0]
    assert not got.adjacency.any()       # robot 1's cells never touch robot 0's within its disk
    assert got.mass[1] == 0.0 and got.disk_mass[1] == 0.0   # its disk misses the grid
    np.testing.assert_array_equal(got.centroid[1], pos[1])
    # Zero sensing radius: only the cell centre the robot sits on.
    zero = limited_cells(pos, np.ones(2), dens, 10.0, 0.0, 25.0)
    assert zero.mass[0] == 1.0 and zero.mass[1] == 0.0


def test_cells_with_holes():
    """A slow robot's island inside a fast robot's cell: the fast cell's rows through the island
    come in two runs, and the island's only neighbour is the fast robot."""
    pos = np.array([[20.3, 20.6], [26.1, 21.2], [40.0, 40.0], [5.2, 38.0]])
    spd = np.array([10.0, 4.0, 10.0, 9.0])
    dens = np.random.default_rng(4).uniform(0, 1, (48, 48))
    for rs, rc in ((math.inf, math.inf), (12.0, math.inf), (30.0, 20.0), (9.0, 30.0)):
        got = limited_cells(pos, spd, dens, 48.0, rs, rc)
        want, masks = reference(pos, spd, dens, 48.0, rs, rc)
        assert_matches(got, want)
        for i in range(4):
            np.testing.assert_array_equal(limited_mask(pos, spd, 48, 48.0, rs, rc, i), masks[i])
    full = limited_cells(pos, spd, dens, 48.0, math.inf, math.inf)
    assert full.adjacency[0, 1] and full.adjacency[1, 0] and full.adjacency[1].sum() == 1
    rows = partition(pos, spd, dens, 48.0).labels == 0
    assert any(np.count_nonzero(np.diff(r.astype(int)) == 1) + r[0] > 1 for r in rows)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_neighbours_of_any_labelling(nrow, ncol, seed):
    """The neighbour search (runs of i's cells, scans, owners of unlabelled cells) against every
    cell edge of an arbitrary labelled box, cells in several runs and ties included."""
    rng = np.random.default_rng(seed)
    # Many robots, so that most labels touch i's cells at one edge at most: a missed edge shows.
    i, N = 0, 200
    # Robot i far away, so an unlabelled cell's owner is never i (as in the kernel, where i is
    # beaten in those blocks); the others on a lattice of half cells, equal speeds: ties.
    rob = np.array([np.r_[1e3, rng.integers(0, 2 * ncol, N - 1) * 0.5],
                    np.r_[1e3, rng.integers(0, 2 * nrow, N - 1) * 0.5], np.ones(N)])
    cs = np.arange(max(nrow, ncol) + 16) + 0.5
    lab = rng.integers(1, N, (nrow, ncol))
    special = rng.uniform(0, 1, (nrow, ncol))
    lab = np.where(special < 0.1, sensing._OUTSIDE, lab)
    lab = np.where((special >= 0.1) & (special < 0.2), sensing._ELSEWHERE, lab)
    lab = np.where(rng.uniform(0, 1, (nrow, ncol)) < rng.uniform(0.1, 0.9), i, lab)
    lab = lab.astype(np.int64)
    aux = np.zeros(3 * nrow + 6 * nrow * ncol, dtype=np.int64)
    sensing._box_sums(i, lab, np.zeros((nrow, ncol)), cs, 0, 0, nrow, ncol, 0.0, 0.0, 1.0, aux)
    cand = np.array([np.arange(N), np.zeros(N)], dtype=np.int64)
    adj = np.zeros((N, N), dtype=bool)
    sensing._neighbours(i, lab.copy(), aux, nrow, ncol, cand, N, rob, cs, 0, 0, adj)
    want = np.zeros(N, dtype=bool)
    for r in range(nrow):
        for c in range(ncol):
            for rr, cc in ((r, c + 1), (r + 1, c)):
                if rr >= nrow or cc >= ncol or (lab[r, c] == i) == (lab[rr, cc] == i):
                    continue
                v, (yr, xc) = ((lab[rr, cc], (rr, cc)) if lab[r, c] == i
                               else (lab[r, c], (r, c)))
                if v == sensing._ELSEWHERE:
                    t2 = (cs[xc] - rob[0]) ** 2 + (cs[yr] - rob[1]) ** 2
                    v = int(np.argmin(t2))   # ties to the lowest index
                if v != sensing._OUTSIDE:
                    want[v] = True
    np.testing.assert_array_equal(adj[i], want)
    assert not adj[1:].any()


@settings(max_examples=500, deadline=None)
@given(st.integers(1, 60), st.sampled_from([0.01, 0.5, 1.0, 1.7]),
       st.one_of(st.floats(-1e3, 1e3), st.integers(-400, 400).map(lambda k: k * 0.25),
                 st.floats(-1e17, 1e17)),
       st.one_of(st.floats(0, 1e3), st.integers(0, 400).map(lambda k: k * 0.25),
                 st.sampled_from([0.0, math.inf, 1e17])),
       st.booleans(), st.sampled_from([1.0, 1.0, 0.5, 0.97, 1.03, 3.0]))
def test_span_is_exact(n, h, p, r, pad, skew):
    """The row / column range search equals the test applied to every centre, however far the
    robot and however wrong the geometric estimate (rounding, huge values, ties on the edge; a
    skewed cell size stands in for an estimate that rounding put off)."""
    cs = (np.arange(n + 16 * pad, dtype=np.float64) + 0.5) * h
    r2 = r * r
    inside = np.flatnonzero((cs[:n] - p) * (cs[:n] - p) <= r2)
    lo, hi = sensing._span(cs, n, h * skew, p, r2)
    if inside.size == 0:
        assert lo == hi
    else:
        assert (lo, hi) == (inside[0], inside[-1] + 1)
        assert inside.size == hi - lo   # contiguous


def test_far_positions_are_exact():
    """A robot far outside Q with a radius reaching back in: the row and span searches stay exact
    when their geometric estimates are far off."""
    rng = np.random.default_rng(2)
    pos, spd, dens = random_case(rng, 5, 30)
    pos[1] = (1e6, 50.0)
    pos[2] = (-3e5, -4e5)
    for rs in (1e6 + 40.0, 5e5 + 30.0, 1e6 - 60.0):
        got = limited_cells(pos, spd, dens, 100.0, rs, math.inf)
        want, _ = reference(pos, spd, dens, 100.0, rs, math.inf)
        assert_matches(got, want)


def test_core_writes_every_output():
    """The simulator's entry: preallocated arrays full of garbage come back fully overwritten,
    equal to limited_cells, with an empty ``active`` meaning all robots."""
    rng = np.random.default_rng(3)
    pos, spd, dens = random_case(rng, 12, 100)
    want = limited_cells(pos, spd, dens, 100.0, 15.0, 30.0)
    out = (np.full(12, np.nan), np.full((12, 2), np.nan), np.full(12, np.nan),
           np.full(12, np.nan), np.ones((12, 12), bool), np.ones((12, 12), bool))
    for active in (np.empty(0, bool), np.ones(12, bool)):
        _limited_core(pos, spd, dens, 1.0, 15.0, 30.0, active, *out)
        for name, got in zip(FIELDS, out):
            np.testing.assert_array_equal(got, getattr(want, name), err_msg=name)


def test_errors_name_the_argument():
    pos, spd, dens = np.zeros((2, 2)), np.ones(2), np.ones((4, 4))
    for bad in (-1.0, math.nan, -math.inf):
        for k, name in enumerate(("sensing_radius", "comm_radius")):
            radii = [1.0, 1.0]
            radii[k] = bad
            with pytest.raises(ValueError, match=name):
                limited_cells(pos, spd, dens, 4.0, *radii)
            with pytest.raises(ValueError, match=name):
                limited_mask(pos, spd, 4, 4.0, *radii, 0)
    with pytest.raises(TypeError, match="sensing_radius"):
        limited_cells(pos, spd, dens, 4.0, "far", 1.0)
    with pytest.raises(ValueError, match="positions"):
        limited_cells(np.zeros((2, 3)), spd, dens, 4.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="positions"):
        limited_cells(np.array([[0.0, np.nan], [1.0, 1.0]]), spd, dens, 4.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="speeds"):
        limited_cells(pos, np.ones(3), dens, 4.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="speeds"):
        limited_cells(pos, np.array([1.0, 0.0]), dens, 4.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="density"):
        limited_cells(pos, spd, np.ones((4, 5)), 4.0, 1.0, 1.0)
    for bad in (-1.0, math.nan, math.inf):
        worse = dens.copy()
        worse[2, 3] = bad
        with pytest.raises(ValueError, match="density"):
            limited_cells(pos, spd, worse, 4.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="side"):
        limited_cells(pos, spd, dens, 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="active"):
        limited_cells(pos, spd, dens, 4.0, 1.0, 1.0, active=np.ones(3, bool))
    with pytest.raises(ValueError, match="density_shape"):
        limited_mask(pos, spd, (4, 5), 4.0, 1.0, 1.0, 0)
    for shape in (0, 4.0, True, None, (4,), (4, 4, 4)):
        with pytest.raises(ValueError, match="density_shape"):
            limited_mask(pos, spd, shape, 4.0, 1.0, 1.0, 0)
    with pytest.raises(ValueError, match="robot index"):
        limited_mask(pos, spd, 4, 4.0, 1.0, 1.0, 2)

"""Generalized (multiplicatively weighted) Voronoi partition of a gridded risk density.

This module holds the partition kernel every env step runs: each grid cell goes to the robot that
reaches it first (least ``‖p_i − q‖ / v_i``), and per robot it accumulates, by midpoint
quadrature, the cell's risk mass, centroid and time cost ``∫_{V_i} t_i² ψ``, optionally the
marginal (difference) reward ``H_t(without i) − H_t`` and ``∫_{V_i} t_i ψ``, plus the cell labels
and which cells touch.

* :func:`partition` — the fused numba kernel: one pass over the grid, no N×G temporaries, tile
  pruning of the robots for large N, both cores above a work threshold. Results do not depend on
  the number of threads (fixed chunks, reduced in order).
* :func:`partition_batch` — the same kernel for B independent envs, one env per thread.
* :func:`partition_numpy` — the plain numpy broadcasting reference (N×G temporaries), the baseline
  the tests and ``benchmarks/bench_kernel.py`` compare against.

Squared times are computed in all of them as ``((qx-px)*(qx-px) + (qy-py)*(qy-py)) * w`` with
``w = 1/v²``, in that order, so the kernel's labels are bit-identical to the reference's; ties go
to the lowest robot index.

Precision: the kernel can label in float32 (``precision="float32"``: robot and cell coordinates,
``1/v²``, the time buffers and comparisons), so its labelling loops run twice as many cells per
vector instruction; pruning bounds and every sum stay float64. A float32 label may then differ
from float64's, but only at a cell where the two robots' exact times are within
``2⁻²⁰·(t_best + side/v_min)`` of each other (``v_min`` the slower of the two; derivation and the
integrals' bounds in :func:`partition`). float64 is the default, bit-identical to the reference.

How the kernel works: the grid is cut into 16×16-cell tiles. For each tile, only robots whose
least time to the tile is at most the smallest worst-case time of any robot (the second smallest
with ``marginal``) can own a cell there; with 64 robots or more they are first pruned per
128×128-cell superblock. Then a candidate is dropped if the candidate of least worst-case time
(with ``marginal``, each of the two least) is faster at every point of the tile, by a margin far
above rounding. A tile's cells are labelled by vectorised robot-by-robot minimum loops
over its cells in flat order (their coordinates laid out once per grid), then summed per owner
(found by a scan of the labels when there are 3 candidates or more) by vectorised masked
reductions; cell edges between robots come from comparing neighbouring labels, and need no scan
when a tile has two owners. A row of tiles is a chunk,
with sums of its own; chunks are reduced in order, so the result does not depend on how many
threads ran them. Memory is O(N² + G): labels, adjacency, per-chunk sums.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange
from numba.extending import overload

__all__ = ["BatchCellStats", "CellStats", "lloyd_batch", "partition", "partition_batch",
           "partition_numpy"]

_TILE = 16  # cells per tile side; a chunk (unit of parallel work and of reduction) is a tile row
# From this many candidates a tile's owners are found by a scan of its labels, so the masked sums
# run once per owner rather than once per candidate (below it the scan costs more than it saves).
_SCAN_NC = 3
_SUPER = 8 * _TILE  # superblock side, cells: for many robots, prune per superblock, then per tile
_SUPER_MIN_N = 64  # fewer robots than this: prune each tile from all of them directly
# Grid cells from which both cores are used (from 500²). On a quiet machine two cores already pay
# off from ~150², but a worker thread that the OS deschedules stalls a call by a time slice (about
# 8 ms, measured on a loaded 2-core machine), so only calls of several milliseconds go parallel.
_PARALLEL_CELLS = 250_000
_SLACK = 1.0 + 1e-12  # widens pruning bounds past rounding, so pruning never changes a label
_MARGIN = 2.0**-40  # relative margin of _undominated's test, far above its and the labels' rounding
_FMAX = np.finfo(np.float64).max
_U = np.uint64
_ULP32 = 2.0**-24  # float32 unit roundoff: bound on the relative error of rounding to float32
# Labelling precisions: the dtype of the robot and cell coordinates, 1/v² and the time buffers.
_PRECISIONS = {"float64": np.float64, "float32": np.float32}
_NF = 6  # accumulated fields: mass, Σψx, Σψy, cost, marginal, mean time

# Error codes the kernels return (raising inside numba would lose the messages' detail).
_OK, _BAD_POSITIONS, _BAD_SPEEDS, _BAD_DENSITY, _NO_ACTIVE = 0, 1, 2, 3, 4
_BAD_SPEEDS_LOW_PRECISION = 5
_MESSAGES = {
    _BAD_POSITIONS: "{positions} must be finite (no NaN or inf)",
    _BAD_SPEEDS: "{speeds} must be positive and finite, and large enough that 1/speed**2 is finite",
    _BAD_SPEEDS_LOW_PRECISION: ("{speeds} must lie between about 5.4e-20 and 9.2e18 with "
                                "precision='float32' (1/speed**2 must be a normal float32)"),
    _BAD_DENSITY: "{density} must be finite and non-negative",
    _NO_ACTIVE: "{active} must mark at least one robot as active",
}
_ALL_ACTIVE = np.empty(0, dtype=np.bool_)  # sentinel the kernels read as "every robot active"


# Not frozen: a frozen dataclass's __init__ sets each field through object.__setattr__, ~0.8 µs
# more per construction, and one is built at every env step.
@dataclass(slots=True)
class CellStats:
    """Per-robot integrals over the robots' generalized Voronoi cells (one env, one instant).

    Attributes:
        mass: (N,) ``M_i = ∫_{V_i} ψ``.
        centroid: (N, 2) ``C_i = ∫_{V_i} q ψ / M_i``; the robot's own position where ``M_i = 0``.
        cost: (N,) ``∫_{V_i} t_i² ψ`` with ``t_i = ‖p_i − q‖ / v_i``; ``H_t = cost.sum()``.
        neighbors: (P, 2) int64 pairs ``i < j`` of robots whose cells share a grid edge, sorted.
        adjacency: (N, N) bool, symmetric, False diagonal; the same pairs as a matrix.
        labels: (n, n) int32 owner of each grid cell, ``labels[iy, ix]``.
        marginal: (N,) ``H_t(without i) − H_t`` (``inf`` for a sole active robot), if requested.
        mean_time: (N,) ``∫_{V_i} t_i ψ``, if requested.
        gradient: (N, 2) ``∂H_t/∂p_i``, from the geodesic kernel
            (:func:`~tocc_env.geodesic.geodesic_partition`); ``None`` from the Euclidean one,
            where it is ``(2/v_i²) M_i (p_i − C_i)`` (eq. 10).
    """

    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    neighbors: np.ndarray
    adjacency: np.ndarray
    labels: np.ndarray
    marginal: np.ndarray | None = None
    mean_time: np.ndarray | None = None
    gradient: np.ndarray | None = None

    @property
    def time_cost(self) -> float:
        """The time-cost metric ``H_t = Σ_i ∫_{V_i} t_i² ψ``."""
        return float(self.cost.sum())

    @property
    def total_mass(self) -> float:
        """``∫_Q ψ``, the risk mass of the whole area."""
        return float(self.mass.sum())


@dataclass(frozen=True, slots=True)
class BatchCellStats:
    """:class:`CellStats` for B envs at once (leading axis B); no pair lists, and labels
    (B, n, n) int32 only if requested (else None)."""

    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    adjacency: np.ndarray
    marginal: np.ndarray | None = None
    labels: np.ndarray | None = None

    @property
    def time_cost(self) -> np.ndarray:
        """(B,) ``H_t`` of each env."""
        return self.cost.sum(axis=1)


# ---- numba kernel ------------------------------------------------------------------------------
@njit(cache=True)
def _prepare(positions, speeds, active, n, h, lco):
    """Check the robots, and derive what every chunk reads: 1/v², active indices, cell centres.

    ``rob`` holds x, y and 1/v² again in the labelling precision (the dtype of ``lco``); pruning
    and the outputs read the float64 ``px``, ``py``, ``w``.
    """
    N = positions.shape[0]
    px = np.empty(N)
    py = np.empty(N)
    w = np.empty(N)
    rob = np.empty((3, N), dtype=lco.dtype)
    act = np.empty(N, dtype=np.int64)
    code = _OK
    nact = 0
    for i in range(N):
        x = positions[i, 0]
        y = positions[i, 1]
        if not (abs(x) <= _FMAX and abs(y) <= _FMAX):
            code = _BAD_POSITIONS
        v = speeds[i]
        v2 = v * v
        ok = v > 0.0 and v <= _FMAX and v2 > 0.0
        wi = 1.0 / v2 if ok else 0.0
        if not (ok and wi <= _FMAX) and code == _OK:
            code = _BAD_SPEEDS
        px[i] = x
        py[i] = y
        w[i] = wi
        rob[0, i] = x
        rob[1, i] = y
        rob[2, i] = wi
        # The float32 tolerance assumes 1/v² is rounded with full relative precision (a normal
        # float32, not 0, subnormal or inf); in float64 the round trip is exact and this never
        # fails.
        if code == _OK and not abs(np.float64(rob[2, i]) - wi) <= wi * _ULP32:
            code = _BAD_SPEEDS_LOW_PRECISION
        if active.shape[0] == 0 or active[i]:
            act[nact] = i
            nact += 1
    if code == _OK and nact == 0:
        code = _NO_ACTIVE
    centres = np.empty(n)
    for k in range(n):
        centres[k] = (k + 0.5) * h
    return code, px, py, w, rob, act[:nact], centres


@njit(cache=True, inline="always")
def _select(src, px, py, w, x0, x1, y0, y1, two, out, lbuf):
    """Robots of ``src`` that may be fastest (``two``: or second fastest) somewhere in a rectangle.

    A robot can win a cell only if its least time to the rectangle is at most the smallest, over
    robots, of the largest time to it (the second smallest when the runner-up is needed too).
    Order is kept, so ties still go to the lowest index.
    """
    u1 = np.inf
    u2 = np.inf
    for k in range(src.shape[0]):
        i = src[k]
        p = px[i]
        q = py[i]
        dxl = max(x0 - p, p - x1, 0.0)
        dyl = max(y0 - q, q - y1, 0.0)
        dxu = max(p - x0, x1 - p)
        dyu = max(q - y0, y1 - q)
        wi = w[i]
        lbuf[k] = (dxl * dxl + dyl * dyl) * wi
        ub = (dxu * dxu + dyu * dyu) * wi
        if ub < u1:
            u2 = u1
            u1 = ub
        elif ub < u2:
            u2 = ub
    thr = (u2 if two else u1) * _SLACK
    m = 0
    for k in range(src.shape[0]):
        if lbuf[k] <= thr:
            out[m] = src[k]
            m += 1
    return m


@njit(cache=True, inline="always")
def _worst(i, px, py, w, x0, x1, y0, y1):
    """Robot ``i``'s largest squared time to a rectangle."""
    dxu = max(px[i] - x0, x1 - px[i])
    dyu = max(py[i] - y0, y1 - py[i])
    return (dxu * dxu + dyu * dyu) * w[i]


@njit(cache=True, inline="always")
def _beats(i, ui, j, uj, px, py, w, x0, x1, y0, y1):
    """Whether robot ``i`` is faster than robot ``j`` everywhere in a rectangle, by a margin
    (``ui``, ``uj``: their worst-case squared times there).

    ``t_i² − t_j²`` is a quadratic in x plus one in y, so its maximum over the rectangle is at
    most, per axis, the larger end value plus ``max(0, w_j − w_i)·L²/4`` (L the side: the
    concave case's bulge over its chord). The test asks that bound to be below
    ``−2⁻⁴⁰·(u_i + u_j)``, which covers its own rounding and the labels' (a few ulps of each
    ``t²``, at most ``u``) many times over: then ``t_i² < t_j²`` holds as rounded at every cell.
    (With float32 labels, ``j`` is then nowhere the exact fastest, so their tolerance still
    holds.) False for NaN or an infinite margin (overflowed times).
    """
    p = px[i]
    q = py[i]
    r = px[j]
    s = py[j]
    wi = w[i]
    wj = w[j]
    bulge = max(0.0, wj - wi) * 0.25
    gx = max(wi * ((x0 - p) * (x0 - p)) - wj * ((x0 - r) * (x0 - r)),
             wi * ((x1 - p) * (x1 - p)) - wj * ((x1 - r) * (x1 - r))) + bulge * (x1 - x0) ** 2
    gy = max(wi * ((y0 - q) * (y0 - q)) - wj * ((y0 - s) * (y0 - s)),
             wi * ((y1 - q) * (y1 - q)) - wj * ((y1 - s) * (y1 - s))) + bulge * (y1 - y0) ** 2
    return gx + gy < -_MARGIN * (ui + uj)


@njit(cache=True, inline="always")
def _undominated(cand, nc, px, py, w, x0, x1, y0, y1, two):
    """Drop from ``cand[:nc]`` the robots beaten everywhere in the rectangle by its robot of
    least worst-case time (``two``: and by that of the second least), order kept.

    ``_select`` compares one robot's least time with another's worst; this compares times cell
    by cell (:func:`_beats`), so it drops most candidates that would own nothing (``two``:
    that would be neither fastest nor runner-up anywhere), and never changes a label or time.
    """
    b1 = 0
    b2 = 0
    u1 = np.inf
    u2 = np.inf
    for k in range(nc):
        u = _worst(cand[k], px, py, w, x0, x1, y0, y1)
        if u < u1:
            b2 = b1
            u2 = u1
            b1 = k
            u1 = u
        elif u < u2:
            b2 = k
            u2 = u
    i1 = cand[b1]
    i2 = cand[b2]
    m = 0
    for k in range(nc):
        j = cand[k]
        if k != b1 and not (two and k == b2):
            uj = _worst(j, px, py, w, x0, x1, y0, y1)
            if (_beats(i1, u1, j, uj, px, py, w, x0, x1, y0, y1)
                    and not (two and not _beats(i2, u2, j, uj, px, py, w, x0, x1, y0, y1))):
                continue
        cand[m] = j
        m += 1
    return m


@njit(cache=True)
def _superblock(s, nsb, act, px, py, w, centres, two, out, lbuf):
    """Candidates of superblock ``s`` (row-major in an nsb×nsb grid of _SUPER-cell squares)."""
    n = centres.shape[0]
    ys = (s // nsb) * _SUPER
    xs = (s % nsb) * _SUPER
    ye = min(ys + _SUPER, n) - 1
    xe = min(xs + _SUPER, n) - 1
    return _select(act, px, py, w, centres[xs], centres[xe], centres[ys], centres[ye], two, out,
                   lbuf)


@njit(cache=True, inline="always")
def _label(cands, nc, rob, cxt, cyt, cnt, best, second, lab, do_marg):
    """Fastest robot (and runner-up time) of each of a tile's ``cnt`` cells, in flat tile order.

    All arithmetic and comparisons here are in the dtype of ``rob``, ``cxt`` and ``best``.
    """
    # The first candidate seeds the minimum (not +inf), so even an overflowed inf time has an
    # owner, as with argmin.
    cnt = _U(cnt)
    i = cands[0]
    p = rob[0, i]
    q = rob[1, i]
    wi = rob[2, i]
    k0 = 1
    if do_marg and nc >= 2:
        # The first two seed together: one pass that stores the minimum and the runner-up,
        # rather than a seeding pass, a +inf pass and one that reloads and rewrites all three.
        # Ties go to the first, as below, so labels and times are the one-by-one minimum's.
        i2 = cands[1]
        p2 = rob[0, i2]
        q2 = rob[1, i2]
        w2 = rob[2, i2]
        for j in range(cnt):
            dx = cxt[j] - p
            dy = cyt[j] - q
            t = (dx * dx + dy * dy) * wi
            dx = cxt[j] - p2
            dy = cyt[j] - q2
            t2 = (dx * dx + dy * dy) * w2
            lt = t2 < t
            best[j] = t2 if lt else t
            second[j] = t if lt else t2
            lab[j] = i2 if lt else i
        k0 = 2
    else:
        for j in range(cnt):
            dx = cxt[j] - p
            dy = cyt[j] - q
            best[j] = (dx * dx + dy * dy) * wi
            lab[j] = i
        if do_marg:
            for j in range(cnt):
                second[j] = np.inf
    # Branch-free selects, so LLVM vectorises the robot-vs-tile loops.
    for k in range(k0, nc):
        i = cands[k]
        p = rob[0, i]
        q = rob[1, i]
        wi = rob[2, i]
        if do_marg:
            for j in range(cnt):
                dx = cxt[j] - p
                dy = cyt[j] - q
                t = (dx * dx + dy * dy) * wi
                b = best[j]
                s = second[j]
                lt = t < b
                second[j] = b if lt else (t if t < s else s)  # noqa: FURB136 (min() is slower)
                best[j] = t if lt else b
                lab[j] = i if lt else lab[j]
        else:
            for j in range(cnt):
                dx = cxt[j] - p
                dy = cyt[j] - q
                t = (dx * dx + dy * dy) * wi
                lt = t < best[j]
                best[j] = t if lt else best[j]
                lab[j] = i if lt else lab[j]


# Inlined at numba's level: LLVM never inlines a call between numba functions, and passing arrays
# to one costs dozens of instructions and reference counting.
@njit(cache=True, inline="always")
def _link(adj, a, b):
    adj[a, b] = True
    adj[b, a] = True


@njit(cache=True)
def _scratch(N, lco):
    """Per-chunk work arrays, reused across its tiles (flat tile order): best and second-best
    times in the labelling dtype (that of ``lco``), the same widened to float64, and density;
    owners (int32, so that float32 labelling vectorises as wide as its times); the tile's
    candidates, the owners among them and a zeroed seen-flag per robot (rows of one array),
    pruning bounds, per-candidate tile sums."""
    return (np.empty((2, _TILE * _TILE), dtype=lco.dtype), np.empty((3, _TILE * _TILE)),
            np.empty(_TILE * _TILE, dtype=np.int32), np.zeros((3, N), dtype=np.int64), np.empty(N),
            np.empty((N, _NF)))


def _widened(t, buf, cnt):
    """``t[:cnt]`` as float64: ``t`` itself if it is float64, else converted into ``buf``."""
    raise NotImplementedError("only callable from numba-compiled code")


# Resolved per dtype when numba compiles the caller, so the float64 kernel pays nothing.
@overload(_widened, inline="always")
def _widened_impl(t, buf, cnt):
    if t.dtype == numba.types.float64:
        return lambda t, buf, cnt: t

    def widen(t, buf, cnt):
        for j in range(_U(cnt)):
            buf[j] = t[j]
        return buf

    return widen


@njit(cache=True)
def _chunk(c, px, py, w, rob, act, centres, co, lco, density, sb_ptr, sb_list, nsb, do_marg,
           do_mt, check, labels, adj, acc, touched, tlist, tbuf, fbuf, lab, cands, lbuf, tsum):
    """Label and integrate one tile row of the grid into this chunk's own sums.

    Cells are labelled in the dtype of ``rob``, ``lco`` and ``tbuf``, and summed in float64 (with
    the coordinates ``co``, the same array as ``lco`` when labelling in float64). Returns the
    number of robots touched (listed in ``tlist`` in first-touch order) and, with ``check``,
    whether a density value was negative or not finite. Hot loops take no slices (a slice is a view with atomic
    reference counting) and index with unsigned integers (a signed index costs numba's
    negative-index wraparound test on every access).
    """
    n = density.shape[0]
    r0 = c * _TILE
    r1 = min(r0 + _TILE, n)
    th = r1 - r0
    best = tbuf[0]
    second = tbuf[1]
    best64 = fbuf[0]
    second64 = fbuf[1]
    dt = fbuf[2]
    dflat = density.reshape(n * n)
    lflat = labels.reshape(n * n)
    cand = cands[0]
    own = cands[1]
    seen = cands[2]   # all zero between tiles
    nt = 0
    bad = False
    for tx0 in range(0, n, _TILE):
        tx1 = min(tx0 + _TILE, n)
        tw = tx1 - tx0
        src = act
        if nsb > 0:
            s = (r0 // _SUPER) * nsb + tx0 // _SUPER
            src = sb_list[sb_ptr[s]:sb_ptr[s + 1]]
        x0 = centres[tx0]
        x1 = centres[tx1 - 1]
        y0 = centres[r0]
        y1 = centres[r1 - 1]
        nc = _select(src, px, py, w, x0, x1, y0, y1, do_marg, cand, lbuf)
        # Each candidate costs a labelling pass: drop those that can own no cell here (with
        # ``marginal``, nor be a runner-up).
        if nc > (2 if do_marg else 1):
            nc = _undominated(cand, nc, px, py, w, x0, x1, y0, y1, do_marg)
        v = 1 if tw == _TILE else 2
        cxt = co[tx0 // _TILE, 0]
        cyt = co[c, v]
        cnt = th * tw
        # Copied and checked in one pass (a second pass over dt costs more than the compares);
        # LLVM hoists the loop-invariant ``check`` out, so an unchecked copy pays nothing for it.
        good = 0
        for r in range(th):
            row = _U(r * tw)
            cell = _U((r0 + r) * n + tx0)
            for k in range(_U(tw)):
                x = dflat[cell + k]
                dt[row + k] = x
                if check:
                    good += 1 if x >= 0.0 and x <= _FMAX else 0
        bad |= check and good != cnt
        _label(cand, nc, rob, lco[tx0 // _TILE, 0], lco[c, v], cnt, best, second, lab, do_marg)
        no = nc   # owners among the candidates, in ascending order like them
        if nc >= _SCAN_NC:
            for j in range(_U(cnt)):
                seen[lab[j]] = 1
            no = 0
            for k in range(nc):
                i = cand[k]
                if seen[i]:
                    seen[i] = 0
                    own[no] = i
                    no += 1
        elif nc == 2 and not _mixed(lab, cnt):
            own[0] = lab[0]   # one owner: its sums run once, unmasked
            no = 1
        else:
            for k in range(nc):
                own[k] = cand[k]
        # Widened once per tile, not once per owner in the sums' masked passes.
        b64 = _widened(best, best64, cnt)
        s64 = _widened(second, second64, cnt if do_marg else 0)
        _tile_sums(own, no, lab, dt, cxt, cyt, b64, s64, cnt, do_marg, do_mt, tsum)
        for k in range(no):
            i = own[k]
            if touched[i] == 0:
                # First touch stores, as 0 + x == x: no zeroing of the chunk's sums needed.
                touched[i] = 1
                tlist[nt] = i
                nt += 1
                for f in range(_NF):
                    acc[i, f] = tsum[k, f]
            else:
                for f in range(_NF):
                    acc[i, f] += tsum[k, f]
        for r in range(th):
            row = _U(r * tw)
            cell = _U((r0 + r) * n + tx0)
            if tx0 > 0 and lflat[cell - _U(1)] != lab[row]:
                _link(adj, lflat[cell - _U(1)], lab[row])
            for k in range(_U(tw)):
                lflat[cell + k] = lab[row + k]
        if no == 2:
            # A tile's cells are connected through their edges: if two robots own them all,
            # cells of the two share an edge, so no scan is needed.
            _link(adj, own[0], own[1])
        elif no > 2:
            _link_inside(lab, th, tw, adj)
    return nt, bad


@njit(cache=True, inline="always")
def _mixed(lab, cnt):
    """Whether the first ``cnt`` labels are not all the same (a branch-free, vectorised test)."""
    first = lab[0]
    diff = 0
    for j in range(_U(cnt)):
        diff |= lab[j] ^ first
    return diff != 0


@njit(cache=True)
def _link_inside(lab, th, tw, adj):
    """Link the owners of cells that share an edge inside a tile (flat tile order, row width tw)."""
    for r in range(th):
        row = _U(r * tw)
        for k in range(_U(1), _U(tw)):
            a = lab[row + k - _U(1)]
            b = lab[row + k]
            if a != b:
                _link(adj, a, b)
        if r > 0:
            for k in range(_U(tw)):
                a = lab[row - _U(tw) + k]
                b = lab[row + k]
                if a != b:
                    _link(adj, a, b)


# Reassociation lets LLVM vectorise these sums (several partial sums per field), contraction
# fuses their multiply-adds. Nothing here decides a label, so it changes integrals in the last
# bits only, the same bits on every call.
@njit(cache=True, fastmath={"reassoc", "contract"})
def _tile_sums(own, no, lab, dt, cxt, cyt, best, second, cnt, do_marg, do_mt, tsum):
    """Per owner ``own[k]`` of a tile (all ``no`` of them, no other robot): Σψ, Σψx, Σψy, Σψt²,
    Σψ(t₂² − t²), Σψt over the cells it owns."""
    cnt = _U(cnt)
    for k in range(no):
        # The label's own type: an int64 owner would widen every int32 label before the compare
        # (a vpmovsxdq per 4 cells, ~10% of a masked pass).
        i = lab.dtype.type(own[k])
        m = 0.0
        sx = 0.0
        sy = 0.0
        cs = 0.0
        mg = 0.0
        mt = 0.0
        # The loops are chosen by the number of owners, never of candidates, so a robot's sums
        # do not depend on how many candidates its tiles had (e.g. with or without
        # ``marginal``, which keeps two per tile). A sole owner owns every cell: no mask.
        if no == 1:
            for j in range(cnt):
                psi = dt[j]
                m += psi
                sx += psi * cxt[j]
                sy += psi * cyt[j]
                cs += psi * best[j]
            if do_marg:
                for j in range(cnt):
                    mg += dt[j] * (second[j] - best[j])
            if do_mt:
                for j in range(cnt):
                    mt += dt[j] * np.sqrt(best[j])
        else:
            # ψ is masked for the coordinates, the product for a time: another robot's time
            # may be inf (0·inf is NaN).
            for j in range(cnt):
                mine = lab[j] == i
                psi = dt[j] if mine else 0.0
                m += psi
                sx += psi * cxt[j]
                sy += psi * cyt[j]
                cs = cs + dt[j] * best[j] if mine else cs
            if do_marg:
                for j in range(cnt):
                    mg += dt[j] * (second[j] - best[j]) if lab[j] == i else 0.0
            if do_mt:
                for j in range(cnt):
                    mt += dt[j] * np.sqrt(best[j]) if lab[j] == i else 0.0
        tsum[k, 0] = m
        tsum[k, 1] = sx
        tsum[k, 2] = sy
        tsum[k, 3] = cs
        tsum[k, 4] = mg
        tsum[k, 5] = mt


@njit(cache=True)
def _finish(px, py, act, labels, adj, acc, tlist, nts, bads, dA, want_pairs):
    """Reduce the chunks' sums in chunk order (so threads never change a bit) and derive outputs."""
    N = px.shape[0]
    n = labels.shape[0]
    nchunk = nts.shape[0]
    for c in range(1, nchunk):
        above = labels[c * _TILE - 1]
        below = labels[c * _TILE]
        for ix in range(n):
            if above[ix] != below[ix]:
                _link(adj, above[ix], below[ix])
    tot = np.zeros((N, _NF))
    code = _OK
    for c in range(nchunk):
        if bads[c]:
            code = _BAD_DENSITY
        for k in range(nts[c]):
            i = tlist[c, k]
            for f in range(_NF):
                tot[i, f] += acc[c, i, f]
    # Rows: mass, cost, marginal, mean time (one array: each returned array costs a boxing).
    sums = np.empty((4, N))
    centroid = np.empty((N, 2))
    for i in range(N):
        m = tot[i, 0]
        sums[0, i] = m * dA
        if m > 0.0:
            centroid[i, 0] = tot[i, 1] / m
            centroid[i, 1] = tot[i, 2] / m
        else:
            centroid[i, 0] = px[i]
            centroid[i, 1] = py[i]
        sums[1, i] = tot[i, 3] * dA
        sums[2, i] = tot[i, 4] * dA
        sums[3, i] = tot[i, 5] * dA
    if act.shape[0] < 2:
        sums[2, act[0]] = np.inf
    if want_pairs:
        pairs = _pairs(adj)
    else:
        pairs = np.empty((0, 2), dtype=np.int64)
    return code, sums, centroid, adj, pairs


@njit(cache=True)
def _pairs(adj):
    N = adj.shape[0]
    cnt = 0
    for i in range(N):
        for j in range(i + 1, N):
            if adj[i, j]:
                cnt += 1
    pairs = np.empty((cnt, 2), dtype=np.int64)
    k = 0
    for i in range(N):
        for j in range(i + 1, N):
            if adj[i, j]:
                pairs[k, 0] = i
                pairs[k, 1] = j
                k += 1
    return pairs


@njit(cache=True)
def _failed(code, N):
    return (code, np.zeros((4, N)), np.zeros((N, 2)), np.zeros((N, N), dtype=np.bool_),
            np.empty((0, 2), dtype=np.int64))


@njit(cache=True)
def _setup(positions, speeds, density, h, lco, active, do_marg):
    """Checks, per-robot constants, output and per-chunk buffers, superblock candidate lists."""
    n = density.shape[0]
    N = positions.shape[0]
    code, px, py, w, rob, act, centres = _prepare(positions, speeds, active, n, h, lco)
    nchunk = (n + _TILE - 1) // _TILE
    nsb = (n + _SUPER - 1) // _SUPER if N >= _SUPER_MIN_N and code == _OK else 0
    # Candidates per superblock, packed (CSR) into a list that grows by doubling.
    sb_ptr = np.zeros(nsb * nsb + 1, dtype=np.int64)
    sb_list = np.empty(nsb * nsb * min(N, 64), dtype=np.int64)
    out = np.empty(N, dtype=np.int64)
    lbuf = np.empty(N)
    for s in range(nsb * nsb):
        m = _superblock(s, nsb, act, px, py, w, centres, do_marg, out, lbuf)
        a = sb_ptr[s]
        if a + m > sb_list.shape[0]:
            grown = np.empty(max(2 * sb_list.shape[0], a + m), dtype=np.int64)
            grown[:a] = sb_list[:a]
            sb_list = grown
        sb_list[a:a + m] = out[:m]
        sb_ptr[s + 1] = a + m
    return (code, px, py, w, rob, act, centres, nsb, sb_ptr, sb_list,
            np.zeros((N, N), dtype=np.bool_), np.empty((nchunk, N, _NF)),
            np.zeros((nchunk, N), dtype=np.uint8), np.empty((nchunk, N), dtype=np.int32),
            np.empty(nchunk, dtype=np.int64), np.empty(nchunk, dtype=np.bool_))


# The cores write the labels into the caller's (n, n) int32 array, so that a batch can hand each
# env its slice of the batch's output instead of copying. Tile coordinates come twice: float64
# (co) for the sums, and in the labelling precision (lco: the same array for float64), whose
# dtype selects it; numba compiles one specialisation per dtype. ``check``: whether to verify that
# the density is finite and non-negative (a caller whose ψ is so by construction skips it).
@njit(cache=True)
def _core_serial(positions, speeds, density, h, co, lco, active, do_marg, do_mt, want_pairs,
                 labels, check):
    (code, px, py, w, rob, act, centres, nsb, sb_ptr, sb_list, adj, acc, touched, tlist, nts,
     bads) = _setup(positions, speeds, density, h, lco, active, do_marg)
    if code != _OK:
        return _failed(code, positions.shape[0])
    tbuf, fbuf, lab, cand, lbuf, tsum = _scratch(positions.shape[0], lco)
    for c in range(nts.shape[0]):
        nts[c], bads[c] = _chunk(c, px, py, w, rob, act, centres, co, lco, density, sb_ptr,
                                 sb_list, nsb, do_marg, do_mt, check, labels, adj, acc[c],
                                 touched[c], tlist[c], tbuf, fbuf, lab, cand, lbuf, tsum)
    return _finish(px, py, act, labels, adj, acc, tlist, nts, bads, h * h, want_pairs)


@njit(cache=True)
def _own_chunk(c, px, py, w, rob, act, centres, co, lco, density, sb_ptr, sb_list, nsb, do_marg,
               do_mt, check, labels, adj, acc, touched, tlist, nts, bads):
    """:func:`_chunk` with scratch of its own, for one parallel task."""
    tbuf, fbuf, lab, cand, lbuf, tsum = _scratch(px.shape[0], lco)
    nts[c], bads[c] = _chunk(c, px, py, w, rob, act, centres, co, lco, density, sb_ptr, sb_list,
                             nsb, do_marg, do_mt, check, labels, adj, acc[c], touched[c],
                             tlist[c], tbuf, fbuf, lab, cand, lbuf, tsum)


# The parallel drivers keep their prange bodies to one call, with the index cast: numba types a
# prange index as int64 in one pass and uint64 in another, and would compile the callee twice.
@njit(cache=True, parallel=True)
def _core_parallel(positions, speeds, density, h, co, lco, active, do_marg, do_mt, want_pairs,
                   labels, check):
    (code, px, py, w, rob, act, centres, nsb, sb_ptr, sb_list, adj, acc, touched, tlist, nts,
     bads) = _setup(positions, speeds, density, h, lco, active, do_marg)
    if code != _OK:
        return _failed(code, positions.shape[0])
    # Chunks write disjoint label rows and only ever set adjacency entries to True, so the
    # threads' interleaving cannot change any output.
    for c in prange(nts.shape[0]):
        _own_chunk(np.int64(c), px, py, w, rob, act, centres, co, lco, density, sb_ptr, sb_list,
                   nsb, do_marg, do_mt, check, labels, adj, acc, touched, tlist, nts, bads)
    return _finish(px, py, act, labels, adj, acc, tlist, nts, bads, h * h, want_pairs)


@njit(cache=True, parallel=True)
def _batch_parallel(positions, speeds, densities, h, co, lco, active, do_marg, want_labels, off,
                    codes, mass, centroid, cost, adjacency, marginal, labels):
    # ``off`` (False) is passed in rather than written here: a literal argument would make numba
    # compile _core_serial and everything under it a second time, specialised on the constant.
    n = densities.shape[1]
    for b in prange(codes.shape[0]):
        e = np.int64(b)
        # Without ``want_labels``, ``labels`` is empty and each env labels into scratch.
        lab = labels[e] if want_labels else np.empty((n, n), dtype=np.int32)
        code, sums, cen, adj, _ = _core_serial(positions[e], speeds[e], densities[e], h, co, lco,
                                               active[e], do_marg, off, off, lab, not off)
        codes[e] = code
        mass[e] = sums[0]
        cost[e] = sums[1]
        marginal[e] = sums[2]
        centroid[e] = cen
        adjacency[e] = adj


# ---- Python entry points -----------------------------------------------------------------------
def _as_array(value, name: str, ndim: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers, got {value!r}") from None
    if a.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D array, got shape {a.shape}")
    # numba compiles read-only or non-contiguous arrays as other types: copy, not recompile.
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, order="C")


def _coerce(positions, speeds, density, side, active, batch: bool):
    """Shapes and dtypes (cheap, O(1) checks); the values are checked by the kernel or numpy."""
    lead = 1 if batch else 0
    pos = _as_array(positions, "positions", 2 + lead)
    if pos.shape[lead] < 1 or pos.shape[lead + 1] != 2:
        want = "(B, N, 2)" if batch else "(N, 2)"
        raise ValueError(f"positions must have shape {want} with N >= 1, got shape {pos.shape}")
    spd = _as_array(speeds, "speeds", 1 + lead)
    if spd.shape != pos.shape[:-1]:
        raise ValueError(f"speeds must have shape {pos.shape[:-1]} (one per robot in positions), "
                         f"got shape {spd.shape}")
    name = "densities" if batch else "density"
    dens = _as_array(density, name, 2 + lead)
    n = dens.shape[-1]
    if n < 1 or dens.shape[-2] != n or (batch and dens.shape[0] != pos.shape[0]):
        want = f"({pos.shape[0]}, n, n)" if batch else "(n, n)"
        raise ValueError(f"{name} must have shape {want} (a square grid, n >= 1), "
                         f"got shape {dens.shape}")
    try:
        s = float(side)
    except (TypeError, ValueError):
        raise ValueError(f"side must be a positive finite number, got {side!r}") from None
    if not 0.0 < s < np.inf:
        raise ValueError(f"side must be a positive finite number, got {side!r}")
    if active is None:
        act = np.empty(pos.shape[:-2] + (0,), dtype=np.bool_) if batch else _ALL_ACTIVE
    else:
        act = np.asarray(active)
        if act.dtype != np.bool_ or act.shape != pos.shape[:-1]:
            raise ValueError(f"active must be a bool array of shape {pos.shape[:-1]}, "
                             f"got dtype {act.dtype} and shape {act.shape}")
        if not (act.flags.c_contiguous and act.flags.writeable):
            act = np.array(act, order="C")
    return pos, spd, dens, s / n, act


@functools.lru_cache(maxsize=16)
def _tile_coords(n: int, h: float, dtype: type) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates of every tile in the kernel's flat tile order, built once per grid:
    (co, lco), float64 for the sums and in ``dtype`` for labelling (the same array for float64;
    float32 ones are the float64 centres rounded).

    ``co[tc, 0]``: x of the cells of a tile in tile column ``tc``, rows of that column's width;
    ``co[tr, 1 + v]``: y of the cells of a tile in tile row ``tr``, rows of width ``_TILE``
    (v = 0) or of the last column's width (v = 1). Tiles at the bottom use the first rows only.
    """
    centres = (np.arange(n, dtype=np.float64) + 0.5) * h   # as the reference computes them
    nt = (n + _TILE - 1) // _TILE
    last = n - (nt - 1) * _TILE
    co = np.zeros((nt, 3, _TILE * _TILE))
    for t in range(nt):
        span = centres[t * _TILE:(t + 1) * _TILE]   # x of tile column t, y of tile row t
        co[t, 0, :_TILE * span.size] = np.tile(span, _TILE)
        for v, width in enumerate((_TILE, last)):
            co[t, 1 + v, :span.size * width] = np.repeat(span, width)
    return co, co.astype(dtype, copy=False)


def _label_dtype(precision: str) -> type:
    try:
        return _PRECISIONS[precision]
    except (KeyError, TypeError):
        allowed = " or ".join(map(repr, _PRECISIONS))
        raise ValueError(f"precision must be {allowed}, got {precision!r}") from None


def _message(code: int, index: str = "", density: str = "density") -> str:
    return _MESSAGES[code].format(positions=f"positions{index}", speeds=f"speeds{index}",
                                  density=f"{density}{index}", active=f"active{index}")


def _uses_parallel(n: int) -> bool:
    """Both cores or one, by grid size (results are bit-identical either way)."""
    return n * n >= _PARALLEL_CELLS and numba.get_num_threads() > 1


def partition(positions: np.ndarray, speeds: np.ndarray, density: np.ndarray, side: float, *,
              active: np.ndarray | None = None, marginal: bool = False,
              mean_time: bool = False, precision: str = "float64") -> CellStats:
    """Generalized Voronoi partition of ``density`` and the per-robot integrals over its cells.

    Args:
        positions: (N, 2) robot positions, m (anywhere finite, inside Q or not).
        speeds: (N,) top speeds ``v_i > 0``, m/s.
        density: (n, n) risk density ``ψ ≥ 0`` on the grid's cell centres, ``density[iy, ix]``.
        side: edge of the square area ``Q = [0, side]²``, m.
        active: (N,) bool; inactive robots own nothing (zero integrals, centroid = position).
        marginal: also compute each robot's ``H_t(without i) − H_t``.
        mean_time: also compute each robot's ``∫_{V_i} t_i ψ``.
        precision: ``"float64"`` or ``"float32"``, the precision cells are labelled in (robot
            and cell coordinates, ``1/v²``, the times compared). Integrals always accumulate in
            float64. float32 labels twice as many cells per vector instruction (the whole call
            gains less: labelling is a part of it); its labels may differ from float64's within
            the tolerance below.

    Raises:
        ValueError: naming the argument when a shape or value is not allowed (with float32 also
            speeds outside about [5.4e-20, 9.2e18] m/s, where ``1/v²`` is not a normal float32).

    float32 tolerance: where a cell's float32 label ``L`` is not its fastest robot ``B``, their
    exact times satisfy ``t_L − t_B ≤ 2⁻²⁰·(t_B + side/min(v_L, v_B))`` (2⁻²⁰ ≈ 9.5e-7: a
    millionth of the best time plus of the time to cross Q). Derivation, with u = 2⁻²⁴ and
    ``s = side/v``: rounding ``p``, ``q`` and ``w = 1/v²`` to float32 (``|q| ≤ side``, so
    ``|p| ≤ side + |q − p|``) and the five float32 operations of ``((qx−px)² + (qy−py)²)·w``
    give ``|t̃² − t²| ≤ 7u·t² + 4√2·u·s·t + 8u²·s²``. As ``t̃²_L ≤ t̃²_B``, ``t²_L − t²_B`` is at
    most the two robots' errors; dividing by ``t_L + t_B`` (or bounding ``t_L − t_B`` by that sum
    where it is below 7u·s) gives ``t_L − t_B ≤ 7u·t_L + 7.2u·s``, below ``2⁻²¹·(t_B + s)``; the
    factor 2 left covers the float64 times' own rounding. Pruning is float64, on the float64
    positions, and never drops ``B`` (its time is at most every robot's worst case over the
    tile), so ``B`` always takes part in the float32 minimum.

    Integrals with float32: ``mass`` and ``centroid`` are float64 sums over the float32 labels,
    as float64 would sum them over those labels. ``cost``, ``mean_time`` and ``marginal`` widen
    each float32 squared time to float64; it is within ``2⁻²¹·(t² + s·t) + 2⁻⁴⁴·s²`` of the exact
    ``t²`` (the time within ``2⁻²¹·(t + 2s)`` of ``t``). Per robot, integrals also move with the
    cells whose labels flip; the total time cost does not: ``|H_t − H_t(float64)| ≤
    2⁻²⁰·(H_t + s_max·T + 2⁻²⁴·s_max²·M)``, with ``s_max = side/min(v)``, ``T = Σ mean_time`` and
    ``M = total_mass`` (float64 values). All this holds while nothing overflows float32:
    distances below ~1e19 m, squared times below ~3e38 s².

    Grids of 250 000 cells (500²) or more use both cores (numba ``prange``); the result is
    bit-identical to one core's. Set ``NUMBA_NUM_THREADS=1`` (or ``numba.set_num_threads(1)``)
    where many envs already share the cores, e.g. one process per env. numba's default
    ``workqueue`` threading layer must not be entered from two Python threads at once.
    """
    dtype = _label_dtype(precision)
    pos, spd, dens, h, act = _coerce(positions, speeds, density, side, active, False)
    n = dens.shape[0]
    core = _core_parallel if _uses_parallel(n) else _core_serial
    labels = np.empty((n, n), dtype=np.int32)
    code, sums, cen, adj, pairs = core(pos, spd, dens, h, *_tile_coords(n, h, dtype), act,
                                       bool(marginal), bool(mean_time), True, labels, True)
    if code:
        raise ValueError(_message(code))
    return CellStats(sums[0], cen, sums[1], pairs, adj, labels, sums[2] if marginal else None,
                     sums[3] if mean_time else None)


def partition_batch(positions: np.ndarray, speeds: np.ndarray, densities: np.ndarray,
                    side: float, *, active: np.ndarray | None = None, marginal: bool = False,
                    precision: str = "float64", labels: bool = False) -> BatchCellStats:
    """:func:`partition` for B independent envs (shapes gain a leading B), one env per thread.

    Bit-identical to calling :func:`partition` on each env in turn, with the same ``precision``.
    ``labels``: also return the cell labels, (B, n, n) int32 in ``BatchCellStats.labels``
    (the kernel writes each env's straight into its slice: no copy).
    """
    dtype = _label_dtype(precision)
    pos, spd, dens, h, act = _coerce(positions, speeds, densities, side, active, True)
    B, N = spd.shape
    n = dens.shape[-1]
    codes = np.empty(B, dtype=np.int64)
    mass = np.empty((B, N))
    cen = np.empty((B, N, 2))
    cost = np.empty((B, N))
    adj = np.empty((B, N, N), dtype=np.bool_)
    marg = np.empty((B, N))
    lab = np.empty((B, n, n) if labels else (0, 0, 0), dtype=np.int32)
    _batch_parallel(pos, spd, dens, h, *_tile_coords(n, h, dtype), act, bool(marginal),
                    bool(labels), False, codes, mass, cen, cost, adj, marg, lab)
    bad = np.flatnonzero(codes)
    if bad.size:
        b = int(bad[0])
        raise ValueError(_message(int(codes[b]), f"[{b}]", "densities"))
    return BatchCellStats(mass, cen, cost, adj, marg if marginal else None,
                          lab if labels else None)


def lloyd_batch(positions: np.ndarray, speeds: np.ndarray, densities: np.ndarray, side: float,
                iterations: int) -> np.ndarray:
    """B teams (B, N, 2) after ``iterations`` steps of the generalized Lloyd map p ← C(p), each
    robot to the centroid of its own generalized Voronoi cell (:func:`partition_batch`, the
    densities (B, n, n) held fixed).

    Each step can only lower H_t on the grid: the centroid minimizes the own cell's cost for the
    cell as it is, and re-partitioning then gives every point its fastest robot. So from any
    start it descends to a local optimum of H_t, the one of the start's basin.
    """
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations must be an integer ≥ 0, got {iterations!r}")
    x = np.array(positions, dtype=float)
    for _ in range(iterations):
        x = partition_batch(x, speeds, densities, side).centroid
    return x


def partition_numpy(positions: np.ndarray, speeds: np.ndarray, density: np.ndarray, side: float,
                    *, active: np.ndarray | None = None, marginal: bool = False,
                    mean_time: bool = False) -> CellStats:
    """The plain numpy reference of :func:`partition`: one (N_active, G) array of squared times.

    Same arguments, outputs and errors; memory O(N·G), so it is meant for tests and baselines.
    """
    pos, spd, dens, h, act = _coerce(positions, speeds, density, side, active, False)
    if not np.isfinite(pos).all():
        raise ValueError(_message(_BAD_POSITIONS))
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        w_all = 1.0 / (spd * spd)
    if not ((spd > 0) & np.isfinite(spd) & np.isfinite(w_all)).all():
        raise ValueError(_message(_BAD_SPEEDS))
    idx = np.arange(pos.shape[0]) if act.size == 0 else np.flatnonzero(act)
    if idx.size == 0:
        raise ValueError(_message(_NO_ACTIVE))
    if not (np.isfinite(dens) & (dens >= 0)).all():
        raise ValueError(_message(_BAD_DENSITY))
    N = pos.shape[0]
    n = dens.shape[0]
    dA = h * h
    c = (np.arange(n, dtype=np.float64) + 0.5) * h
    qx = np.tile(c, n)
    qy = np.repeat(c, n)
    px = pos[idx, 0][:, None]
    py = pos[idx, 1][:, None]
    w = w_all[idx][:, None]
    t2 = ((qx - px) * (qx - px) + (qy - py) * (qy - py)) * w
    k = np.argmin(t2, axis=0)
    best = np.take_along_axis(t2, k[None, :], axis=0)[0]
    owner = idx[k]
    psi = dens.ravel()
    mass = np.bincount(owner, weights=psi, minlength=N)
    mx = np.bincount(owner, weights=psi * qx, minlength=N)
    my = np.bincount(owner, weights=psi * qy, minlength=N)
    cost = np.bincount(owner, weights=psi * best, minlength=N) * dA
    centroid = pos.copy()
    has = mass > 0
    centroid[has, 0] = mx[has] / mass[has]
    centroid[has, 1] = my[has] / mass[has]
    marg = None
    if marginal:
        if idx.size < 2:
            marg = np.zeros(N)
            marg[idx[0]] = np.inf
        else:
            second = np.partition(t2, 1, axis=0)[1]
            marg = np.bincount(owner, weights=psi * (second - best), minlength=N) * dA
    mt = np.bincount(owner, weights=psi * np.sqrt(best), minlength=N) * dA if mean_time else None
    labels = owner.reshape(n, n).astype(np.int32)
    a = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()])
    b = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()])
    diff = a != b
    adjacency = np.zeros((N, N), dtype=bool)
    adjacency[a[diff], b[diff]] = True
    adjacency |= adjacency.T
    neighbors = np.argwhere(np.triu(adjacency)).astype(np.int64)
    return CellStats(mass * dA, centroid, cost, neighbors, adjacency, labels, marg, mt)

"""Generalized (multiplicatively weighted) Voronoi partition of a gridded risk density.

This module holds the partition kernel every env step runs: each grid cell goes to the robot that
reaches it first (least ``‖p_i − q‖ / v_i``), and per robot it accumulates, by midpoint quadrature,
the cell's risk mass, centroid and time cost ``∫_{V_i} t_i² ψ``, optionally the marginal (difference)
reward ``H_t(without i) − H_t`` and ``∫_{V_i} t_i ψ``, plus the cell labels and which cells touch.

* :func:`partition` — the fused numba kernel: one pass over the grid, no N×G temporaries, tile
  pruning of the robots for large N, both cores above a work threshold. Results do not depend on
  the number of threads (fixed chunks, reduced in order).
* :func:`partition_batch` — the same kernel for B independent envs, one env per thread.
* :func:`partition_numpy` — the plain numpy broadcasting reference (N×G temporaries), the baseline
  the tests and ``benchmarks/bench_kernel.py`` compare against.

Squared times are computed in all of them as ``((qx-px)*(qx-px) + (qy-py)*(qy-py)) * w`` with
``w = 1/v²``, in that order, so the kernel's labels are bit-identical to the reference's; ties go
to the lowest robot index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

__all__ = ["BatchCellStats", "CellStats", "partition", "partition_batch", "partition_numpy"]

_TILE = 16  # cells per tile side; a chunk (unit of parallel work and of reduction) is a tile row
_BLOCK_TILES = 4  # tiles per pruning block: robots are pruned per block first, then per tile
_PRUNE_MIN_N = 9  # below this, bounding the robots per tile costs more than it saves
_PARALLEL_WORK = 2_000_000  # min(N, _PRUNED_COST)·G above which both cores pay off
_PRUNED_COST = 24  # rough candidates per cell once pruning is on, for the work estimate
_SLACK = 1.0 + 1e-12  # widens pruning bounds past rounding, so pruning never changes a label
_FMAX = np.finfo(np.float64).max
_NF = 6  # accumulated fields: mass, Σψx, Σψy, cost, marginal, mean time

# Error codes the kernels return (raising inside numba would lose the messages' detail).
_OK, _BAD_POSITIONS, _BAD_SPEEDS, _BAD_DENSITY, _NO_ACTIVE = 0, 1, 2, 3, 4
_MESSAGES = {
    _BAD_POSITIONS: "{positions} must be finite (no NaN or inf)",
    _BAD_SPEEDS: "{speeds} must be positive and finite, and large enough that 1/speed**2 is finite",
    _BAD_DENSITY: "{density} must be finite and non-negative",
    _NO_ACTIVE: "{active} must mark at least one robot as active",
}
_ALL_ACTIVE = np.empty(0, dtype=np.bool_)  # sentinel the kernels read as "every robot active"


@dataclass(frozen=True, slots=True)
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
    """

    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    neighbors: np.ndarray
    adjacency: np.ndarray
    labels: np.ndarray
    marginal: np.ndarray | None = None
    mean_time: np.ndarray | None = None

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
    """:class:`CellStats` for B envs at once (leading axis B); no labels and no pair lists."""

    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    adjacency: np.ndarray
    marginal: np.ndarray | None = None

    @property
    def time_cost(self) -> np.ndarray:
        """(B,) ``H_t`` of each env."""
        return self.cost.sum(axis=1)


# ---- numba kernel ------------------------------------------------------------------------------
@njit(cache=True)
def _prepare(positions, speeds, active, n, h):
    """Check the robots, and derive what every chunk reads: 1/v², active indices, cell centres."""
    N = positions.shape[0]
    px = np.empty(N)
    py = np.empty(N)
    w = np.empty(N)
    act = np.empty(N, dtype=np.int64)
    code = _OK
    nact = 0
    for i in range(N):
        x = positions[i, 0]
        y = positions[i, 1]
        if not (abs(x) <= _FMAX and abs(y) <= _FMAX):
            code = _BAD_POSITIONS
        v = speeds[i]
        wi = 1.0 / (v * v)
        if not (v > 0.0 and v <= _FMAX and wi <= _FMAX) and code == _OK:
            code = _BAD_SPEEDS
        px[i] = x
        py[i] = y
        w[i] = wi
        if active.shape[0] == 0 or active[i]:
            act[nact] = i
            nact += 1
    if code == _OK and nact == 0:
        code = _NO_ACTIVE
    centres = np.empty(n)
    for k in range(n):
        centres[k] = (k + 0.5) * h
    return code, px, py, w, act, nact, centres


@njit(cache=True)
def _select(src, nsrc, px, py, w, x0, x1, y0, y1, two, out, lbuf):
    """Robots of ``src`` that may be fastest (``two``: or second fastest) somewhere in a rectangle.

    A robot can win a cell only if its least time to the rectangle is at most the smallest, over
    robots, of the largest time to it (the second smallest when the runner-up is needed too).
    Order is kept, so ties still go to the lowest index.
    """
    u1 = np.inf
    u2 = np.inf
    for k in range(nsrc):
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
    for k in range(nsrc):
        if lbuf[k] <= thr:
            out[m] = src[k]
            m += 1
    return m


@njit(cache=True)
def _flush(acc, touched, tlist, nt, i, m, sx, sy, cs, mg, mt):
    """Add one run of same-owner cells to the chunk's sums; the first touch stores (0 + x == x)."""
    if touched[i] == 0:
        touched[i] = 1
        tlist[nt] = i
        nt += 1
        acc[i, 0] = m
        acc[i, 1] = sx
        acc[i, 2] = sy
        acc[i, 3] = cs
        acc[i, 4] = mg
        acc[i, 5] = mt
    else:
        acc[i, 0] += m
        acc[i, 1] += sx
        acc[i, 2] += sy
        acc[i, 3] += cs
        acc[i, 4] += mg
        acc[i, 5] += mt
    return nt


@njit(cache=True)
def _chunk(c, px, py, w, act, nact, centres, density, prune, do_marg, do_mt,
           labels, adj, acc, touched, tlist):
    """Label and integrate one tile row of the grid into this chunk's own sums.

    Returns the number of robots touched (listed in ``tlist`` in first-touch order) and whether a
    density value was negative or not finite.
    """
    n = density.shape[0]
    N = px.shape[0]
    r0 = c * _TILE
    r1 = min(r0 + _TILE, n)
    tw = _TILE if prune else n
    bw = _TILE * _BLOCK_TILES if prune else n
    best = np.empty(tw)
    second = np.empty(tw)
    lab = np.empty(tw, dtype=np.int64)
    dy2 = np.empty(N)
    bcand = np.empty(N, dtype=np.int64)
    cand = np.empty(N, dtype=np.int64)
    lbuf = np.empty(N)
    nt = 0
    bad = False
    y0 = centres[r0]
    y1 = centres[r1 - 1]
    for bx0 in range(0, n, bw):
        bx1 = min(bx0 + bw, n)
        nb = nact
        if prune:
            nb = _select(act, nact, px, py, w, centres[bx0], centres[bx1 - 1], y0, y1, do_marg,
                         bcand, lbuf)
        for tx0 in range(bx0, bx1, tw):
            tx1 = min(tx0 + tw, bx1)
            width = tx1 - tx0
            cs_ = centres[tx0:tx1]
            if prune:
                nc = _select(bcand, nb, px, py, w, centres[tx0], centres[tx1 - 1], y0, y1,
                             do_marg, cand, lbuf)
                cands = cand
            else:
                nc = nact
                cands = act
            for iy in range(r0, r1):
                qy = centres[iy]
                for k in range(nc):
                    d = qy - py[cands[k]]
                    dy2[k] = d * d
                # The first candidate seeds the minimum (not +inf), so even an overflowed inf time
                # has an owner, as with argmin.
                i0 = cands[0]
                p = px[i0]
                wi = w[i0]
                d2 = dy2[0]
                for j in range(width):
                    dx = cs_[j] - p
                    best[j] = (dx * dx + d2) * wi
                    lab[j] = i0
                if do_marg:
                    second[:width] = np.inf
                # Branch-free selects let LLVM vectorise the robot-vs-row loops.
                for k in range(1, nc):
                    i = cands[k]
                    p = px[i]
                    wi = w[i]
                    d2 = dy2[k]
                    if do_marg:
                        for j in range(width):
                            dx = cs_[j] - p
                            t = (dx * dx + d2) * wi
                            b = best[j]
                            s = second[j]
                            lt = t < b
                            second[j] = b if lt else (t if t < s else s)
                            best[j] = t if lt else b
                            lab[j] = i if lt else lab[j]
                    else:
                        for j in range(width):
                            dx = cs_[j] - p
                            t = (dx * dx + d2) * wi
                            lt = t < best[j]
                            best[j] = t if lt else best[j]
                            lab[j] = i if lt else lab[j]
                # Sum runs of same-owner cells in registers; y is constant along the row.
                drow = density[iy, tx0:tx1]
                lrow = labels[iy, tx0:tx1]
                cur = lab[0]
                m = 0.0
                sx = 0.0
                cs = 0.0
                mg = 0.0
                mt = 0.0
                for j in range(width):
                    i = lab[j]
                    if i != cur:
                        nt = _flush(acc, touched, tlist, nt, cur, m, sx, m * qy, cs, mg, mt)
                        cur = i
                        m = 0.0
                        sx = 0.0
                        cs = 0.0
                        mg = 0.0
                        mt = 0.0
                    psi = drow[j]
                    if not (psi >= 0.0 and psi <= _FMAX):
                        bad = True
                    bj = best[j]
                    m += psi
                    sx += psi * cs_[j]
                    cs += psi * bj
                    if do_marg:
                        mg += psi * (second[j] - bj)
                    if do_mt:
                        mt += psi * np.sqrt(bj)
                    lrow[j] = i
                nt = _flush(acc, touched, tlist, nt, cur, m, sx, m * qy, cs, mg, mt)
    # Edges inside this tile row; those between tile rows are done once all rows exist.
    for iy in range(r0, r1):
        row = labels[iy]
        for ix in range(n - 1):
            a = row[ix]
            b = row[ix + 1]
            if a != b:
                adj[a, b] = True
                adj[b, a] = True
        if iy + 1 < r1:
            _mark_vertical(row, labels[iy + 1], adj)
    return nt, bad


@njit(cache=True)
def _mark_vertical(row, nxt, adj):
    for ix in range(row.shape[0]):
        a = row[ix]
        b = nxt[ix]
        if a != b:
            adj[a, b] = True
            adj[b, a] = True


@njit(cache=True)
def _finish(positions, px, py, act, nact, labels, adj, acc, tlist, nts, bads, dA, want_pairs):
    """Reduce the chunks' sums in chunk order (so threads never change a bit) and derive outputs."""
    N = px.shape[0]
    nchunk = nts.shape[0]
    for c in range(1, nchunk):
        _mark_vertical(labels[c * _TILE - 1], labels[c * _TILE], adj)
    tot = np.zeros((N, _NF))
    code = _OK
    for c in range(nchunk):
        if bads[c]:
            code = _BAD_DENSITY
        for k in range(nts[c]):
            i = tlist[c, k]
            for f in range(_NF):
                tot[i, f] += acc[c, i, f]
    mass = np.empty(N)
    centroid = np.empty((N, 2))
    cost = np.empty(N)
    marginal = np.empty(N)
    mean_time = np.empty(N)
    for i in range(N):
        m = tot[i, 0]
        mass[i] = m * dA
        if m > 0.0:
            centroid[i, 0] = tot[i, 1] / m
            centroid[i, 1] = tot[i, 2] / m
        else:
            centroid[i, 0] = px[i]
            centroid[i, 1] = py[i]
        cost[i] = tot[i, 3] * dA
        marginal[i] = tot[i, 4] * dA
        mean_time[i] = tot[i, 5] * dA
    if nact < 2:
        marginal[act[0]] = np.inf
    if want_pairs:
        pairs = _pairs(adj)
    else:
        pairs = np.empty((0, 2), dtype=np.int64)
    return code, mass, centroid, cost, adj, labels, marginal, mean_time, pairs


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
def _failed(code, N, n):
    return (code, np.zeros(N), np.zeros((N, 2)), np.zeros(N), np.zeros((N, N), dtype=np.bool_),
            np.zeros((n, n), dtype=np.int32), np.zeros(N), np.zeros(N),
            np.empty((0, 2), dtype=np.int64))


@njit(cache=True)
def _core_serial(positions, speeds, density, h, active, do_marg, do_mt, want_pairs):
    n = density.shape[0]
    N = positions.shape[0]
    code, px, py, w, act, nact, centres = _prepare(positions, speeds, active, n, h)
    if code != _OK:
        return _failed(code, N, n)
    prune = N >= _PRUNE_MIN_N
    nchunk = (n + _TILE - 1) // _TILE
    labels = np.empty((n, n), dtype=np.int32)
    adj = np.zeros((N, N), dtype=np.bool_)
    acc = np.empty((nchunk, N, _NF))
    touched = np.zeros((nchunk, N), dtype=np.uint8)
    tlist = np.empty((nchunk, N), dtype=np.int32)
    nts = np.empty(nchunk, dtype=np.int64)
    bads = np.empty(nchunk, dtype=np.bool_)
    for c in range(nchunk):
        nts[c], bads[c] = _chunk(c, px, py, w, act, nact, centres, density, prune, do_marg, do_mt,
                                 labels, adj, acc[c], touched[c], tlist[c])
    return _finish(positions, px, py, act, nact, labels, adj, acc, tlist, nts, bads, h * h,
                   want_pairs)


@njit(cache=True, parallel=True)
def _core_parallel(positions, speeds, density, h, active, do_marg, do_mt, want_pairs):
    n = density.shape[0]
    N = positions.shape[0]
    code, px, py, w, act, nact, centres = _prepare(positions, speeds, active, n, h)
    if code != _OK:
        return _failed(code, N, n)
    prune = N >= _PRUNE_MIN_N
    nchunk = (n + _TILE - 1) // _TILE
    labels = np.empty((n, n), dtype=np.int32)
    adj = np.zeros((N, N), dtype=np.bool_)
    acc = np.empty((nchunk, N, _NF))
    touched = np.zeros((nchunk, N), dtype=np.uint8)
    tlist = np.empty((nchunk, N), dtype=np.int32)
    nts = np.empty(nchunk, dtype=np.int64)
    bads = np.empty(nchunk, dtype=np.bool_)
    # Chunks write disjoint label rows and only ever set adjacency entries to True, so the
    # threads' interleaving cannot change any output.
    for c in prange(nchunk):
        nt, bad = _chunk(c, px, py, w, act, nact, centres, density, prune, do_marg, do_mt,
                         labels, adj, acc[c], touched[c], tlist[c])
        nts[c] = nt
        bads[c] = bad
    return _finish(positions, px, py, act, nact, labels, adj, acc, tlist, nts, bads, h * h,
                   want_pairs)


@njit(cache=True, parallel=True)
def _batch_parallel(positions, speeds, densities, h, active, do_marg):
    B, N = speeds.shape
    mass = np.empty((B, N))
    centroid = np.empty((B, N, 2))
    cost = np.empty((B, N))
    adjacency = np.empty((B, N, N), dtype=np.bool_)
    marginal = np.empty((B, N))
    codes = np.empty(B, dtype=np.int64)
    for b in prange(B):
        out = _core_serial(positions[b], speeds[b], densities[b], h, active[b], do_marg, False,
                           False)
        codes[b] = out[0]
        mass[b] = out[1]
        centroid[b] = out[2]
        cost[b] = out[3]
        adjacency[b] = out[4]
        marginal[b] = out[6]
    return codes, mass, centroid, cost, adjacency, marginal


# ---- Python entry points -----------------------------------------------------------------------
def _as_array(value, name: str, ndim: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers, got {value!r}") from None
    if a.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-D array, got shape {a.shape}")
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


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
        act = np.ascontiguousarray(act)
    return pos, spd, dens, s / n, act


def _message(code: int, index: str = "", density: str = "density") -> str:
    return _MESSAGES[code].format(positions=f"positions{index}", speeds=f"speeds{index}",
                                  density=f"{density}{index}", active=f"active{index}")


def _uses_parallel(N: int, n: int) -> bool:
    per_cell = N if N < _PRUNE_MIN_N else min(N, _PRUNED_COST)
    return per_cell * n * n > _PARALLEL_WORK and n > _TILE


def partition(positions: np.ndarray, speeds: np.ndarray, density: np.ndarray, side: float, *,
              active: np.ndarray | None = None, marginal: bool = False,
              mean_time: bool = False) -> CellStats:
    """Generalized Voronoi partition of ``density`` and the per-robot integrals over its cells.

    Args:
        positions: (N, 2) robot positions, m (anywhere finite, inside Q or not).
        speeds: (N,) top speeds ``v_i > 0``, m/s.
        density: (n, n) risk density ``ψ ≥ 0`` on the grid's cell centres, ``density[iy, ix]``.
        side: edge of the square area ``Q = [0, side]²``, m.
        active: (N,) bool; inactive robots own nothing (zero integrals, centroid = position).
        marginal: also compute each robot's ``H_t(without i) − H_t``.
        mean_time: also compute each robot's ``∫_{V_i} t_i ψ``.

    Raises:
        ValueError: naming the argument when a shape or value is not allowed.
    """
    pos, spd, dens, h, act = _coerce(positions, speeds, density, side, active, False)
    core = _core_parallel if _uses_parallel(pos.shape[0], dens.shape[0]) else _core_serial
    code, mass, cen, cost, adj, labels, marg, mt, pairs = core(
        pos, spd, dens, h, act, bool(marginal), bool(mean_time), True)
    if code:
        raise ValueError(_message(code))
    return CellStats(mass, cen, cost, pairs, adj, labels, marg if marginal else None,
                     mt if mean_time else None)


def partition_batch(positions: np.ndarray, speeds: np.ndarray, densities: np.ndarray,
                    side: float, *, active: np.ndarray | None = None,
                    marginal: bool = False) -> BatchCellStats:
    """:func:`partition` for B independent envs (shapes gain a leading B), one env per thread.

    Bit-identical to calling :func:`partition` on each env in turn.
    """
    pos, spd, dens, h, act = _coerce(positions, speeds, densities, side, active, True)
    codes, mass, cen, cost, adj, marg = _batch_parallel(pos, spd, dens, h, act, bool(marginal))
    bad = np.flatnonzero(codes)
    if bad.size:
        b = int(bad[0])
        raise ValueError(_message(int(codes[b]), f"[{b}]", "densities"))
    return BatchCellStats(mass, cen, cost, adj, marg if marginal else None)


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
    lo = np.minimum(a[diff], b[diff]).astype(np.int64)
    hi = np.maximum(a[diff], b[diff]).astype(np.int64)
    code = np.unique(lo * N + hi)
    neighbors = np.stack([code // N, code % N], axis=1).reshape(-1, 2)
    adjacency = np.zeros((N, N), dtype=bool)
    adjacency[neighbors[:, 0], neighbors[:, 1]] = True
    adjacency[neighbors[:, 1], neighbors[:, 0]] = True
    return CellStats(mass * dA, centroid, cost, neighbors, adjacency, labels, marg, mt)

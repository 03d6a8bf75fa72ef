"""The geodesic generalized Voronoi partition: arrival times around obstacles.

With obstacles (or a non-convex area) robot i reaches point q in ``t_i(q) = d_free(p_i, q) / v_i``,
d_free the shortest-path length in free space. :func:`geodesic_partition` gives every free grid
cell to the robot of least ``t_i`` and accumulates, per robot, what
:func:`~tocc_env.partition.partition` does (mass, centroid, ``∫ t_i² ψ``, optionally the marginal
reward and ``∫ t_i ψ``) plus the gradient of H_t,

    ∂H_t/∂p_i = ∫_{V_i} (2 t_i / v_i) · (p_i − w_i(q)) / ‖p_i − w_i(q)‖ ψ dq,

w_i(q) the first corner on the shortest path from p_i to q (q itself when it is in sight), which
is eq. (10)'s ``(2/v_i²) M_i (p_i − C_i)`` where the whole cell is in sight.

Distances are exact at the cell centres (see :mod:`tocc_env.geometry`): ``‖p − q‖`` where q is in
sight of p, else ``min_v ‖p − v‖ + table[q, v]`` over the corners v in sight of p. Sight is
tested by shadows: each boundary edge hides from p the wedge behind it, three half-planes in q.
The grid is cut into 16×16-cell tiles; per tile, an edge whose shadow misses the tile's cell
centres is skipped, one that covers them all hides the whole tile, and only the few edges whose
shadow's border crosses the tile are tested cell by cell. Robots are tried per tile in order of
their straight-line lower bound (geodesic ≥ Euclidean), and the search stops at the first whose
bound exceeds the tile's worst best time (second best with ``marginal``): exact, and only the 2–4
robots near a tile are computed. Cells outside free space, and cells no robot can reach (pieces
of free space without robots), belong to nobody: label −1, in no integral.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tocc_env.geometry import FreeSpace
from tocc_env.partition import (
    _BAD_POSITIONS,
    _BAD_SPEEDS,
    _NO_ACTIVE,
    _TILE,
    CellStats,
    _coerce,
    _message,
)

__all__ = ["descent_points", "geodesic_partition"]

# Accumulated fields: mass, Σψx, Σψy, cost, marginal, mean time; mass and Σψq of the cells in
# sight, and the gradient's sum over the cells round a corner.
_NS = 11


@njit(cache=True, inline="always")
def _line(ax, ay, bx, by, sign, out, k):
    """Coefficients of sign·cross(a, b, q) = sign·((bx−ax)(qy−ay) − (by−ay)(qx−ax)) in q."""
    out[k] = -sign * (by - ay)
    out[k + 1] = sign * (bx - ax)
    out[k + 2] = sign * ((by - ay) * ax - (bx - ax) * ay)


@njit(cache=True)
def _shadows(px, py, edges, out):
    """out[e]: three half-planes (a, b, c: a·qx + b·qy + c > 0) whose intersection is the set of
    points q that edge e hides from (px, py); out[e, 9] = 0 where the edge casts no shadow."""
    for e in range(edges.shape[0]):
        cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
        s = (dx - cx) * (py - cy) - (dy - cy) * (px - cx)
        if s == 0.0:
            out[e, 9] = 0.0
            continue
        if s < 0.0:   # orient the edge so that p lies to its left
            cx, cy, dx, dy = dx, dy, cx, cy
        _line(cx, cy, dx, dy, -1.0, out[e], 0)   # beyond the edge's line
        _line(px, py, cx, cy, 1.0, out[e], 3)    # left of the ray p→c
        _line(px, py, dx, dy, -1.0, out[e], 6)   # right of the ray p→d
        out[e, 9] = 1.0


@njit(cache=True, inline="always")
def _span(shadow, i, e, k, x0, x1, y0, y1):
    """(min, max) over a box of half-plane function k of robot i's shadow of edge e."""
    a, b, c = shadow[i, e, k], shadow[i, e, k + 1], shadow[i, e, k + 2]
    lo = c + min(a * x0, a * x1) + min(b * y0, b * y1)
    hi = c + max(a * x0, a * x1) + max(b * y0, b * y1)
    return lo, hi


@njit(cache=True, inline="always")
def _hidden(shadow, i, e, x, y):
    """Whether robot i's shadow of edge e holds (x, y)."""
    return (shadow[i, e, 0] * x + shadow[i, e, 1] * y + shadow[i, e, 2] > 0.0
            and shadow[i, e, 3] * x + shadow[i, e, 4] * y + shadow[i, e, 5] > 0.0
            and shadow[i, e, 6] * x + shadow[i, e, 7] * y + shadow[i, e, 8] > 0.0)


@njit(cache=True, inline="always")
def _by_bound(bound, order):
    """``order``: robot indices by increasing ``bound``, ties by index (insertion sort: a few
    robots per call, and it allocates nothing)."""
    for i in range(bound.size):
        j = i
        while j > 0 and bound[order[j - 1]] > bound[i]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i


@njit(cache=True)
def _core(positions, speeds, density, h, centres, free, edges, verts, table, tmin, active,
          do_marg, do_mt, labels, sums):
    N = positions.shape[0]
    n = density.shape[0]
    E = edges.shape[0]
    V = verts.shape[0]
    act = np.ones(N, dtype=np.bool_) if active.size == 0 else active
    w = np.empty(N)
    for i in range(N):
        w[i] = 1.0 / (speeds[i] * speeds[i])
    # Per robot: its shadows, and the corners in sight with their straight legs.
    shadow = np.zeros((N, E, 10))
    legs = np.full((N, V), np.inf)
    seen = np.zeros((N, V), dtype=np.int64)
    nseen = np.zeros(N, dtype=np.int64)
    for i in range(N):
        if not act[i]:
            continue
        px, py = positions[i, 0], positions[i, 1]
        _shadows(px, py, edges, shadow[i])
        for v in range(V):
            vx, vy = verts[v, 0], verts[v, 1]
            hid = False
            for e in range(E):
                if shadow[i, e, 9] != 0.0 and _hidden(shadow, i, e, vx, vy):
                    hid = True
                    break
            if not hid:
                legs[i, v] = math.hypot(vx - px, vy - py)
                seen[i, nseen[i]] = v
                nseen[i] += 1
    for k in range(sums.shape[0]):
        for i in range(N):
            sums[k, i] = 0.0
    T = _TILE
    nt = (n + T - 1) // T
    best = np.empty(T * T)
    second = np.empty(T * T)
    lab = np.empty(T * T, dtype=np.int64)
    wit = np.empty(T * T, dtype=np.int64)
    bound = np.empty(N)
    order = np.empty(N, dtype=np.int64)
    partial = np.empty(E, dtype=np.int64)
    tx = np.empty(T * T)
    ty = np.empty(T * T)
    tg = np.empty(T * T, dtype=np.int64)
    tfree = np.empty(T * T, dtype=np.bool_)
    t2 = np.empty(T * T)
    via = np.empty(T * T, dtype=np.int64)
    dist = np.empty(T * T)
    bestd = np.empty(T * T)
    rank = np.empty(V)
    cand = np.empty(V, dtype=np.int64)
    for tr in range(nt):
        y_lo, y_hi = tr * T, min((tr + 1) * T, n)
        for tc in range(nt):
            x_lo, x_hi = tc * T, min((tc + 1) * T, n)
            m = 0
            cells = 0
            for iy in range(y_lo, y_hi):
                for ix in range(x_lo, x_hi):
                    tx[m] = centres[ix]
                    ty[m] = centres[iy]
                    tg[m] = iy * n + ix
                    tfree[m] = free[iy, ix]
                    cells += free[iy, ix]
                    m += 1
                    labels[iy, ix] = -1
            if cells == 0:
                continue
            x0, x1 = centres[x_lo], centres[x_hi - 1]
            y0, y1 = centres[y_lo], centres[y_hi - 1]
            for i in range(N):
                if not act[i]:
                    bound[i] = np.inf
                    continue
                gx = max(x0 - positions[i, 0], 0.0, positions[i, 0] - x1)
                gy = max(y0 - positions[i, 1], 0.0, positions[i, 1] - y1)
                bound[i] = (gx * gx + gy * gy) * w[i]
            _by_bound(bound, order)
            for c in range(T * T):
                best[c] = np.inf
                second[c] = np.inf
                lab[c] = -1
                wit[c] = -1
            worst = np.inf
            for oi in range(N):
                i = order[oi]
                if bound[i] == np.inf or bound[i] > worst:
                    break
                px, py = positions[i, 0], positions[i, 1]
                whole = False
                npart = 0
                for e in range(E):
                    if shadow[i, e, 9] == 0.0:
                        continue
                    l0, h0 = _span(shadow, i, e, 0, x0, x1, y0, y1)
                    l1, h1 = _span(shadow, i, e, 3, x0, x1, y0, y1)
                    l2, h2 = _span(shadow, i, e, 6, x0, x1, y0, y1)
                    if h0 <= 0.0 or h1 <= 0.0 or h2 <= 0.0:
                        continue
                    if l0 > 0.0 and l1 > 0.0 and l2 > 0.0:
                        whole = True
                        break
                    partial[npart] = e
                    npart += 1
                nv = 0
                if whole or npart:
                    # The corners in sight, by their lower bound over the tile (insertion: a few
                    # dozen, no allocation); a tile wholly in shadow is no nearer than the least.
                    for k in range(nseen[i]):
                        v = seen[i, k]
                        lb = legs[i, v] + tmin[tr, tc, v]
                        if lb < np.inf:
                            j = nv
                            while j > 0 and rank[j - 1] > lb:
                                rank[j] = rank[j - 1]
                                cand[j] = cand[j - 1]
                                j -= 1
                            rank[j] = lb
                            cand[j] = v
                            nv += 1
                    if whole and (nv == 0 or rank[0] * rank[0] * w[i] > worst):
                        continue
                # Straight-line times of the whole tile (a vectorised loop), then the cells in
                # shadow get their way round, trying corners by their bound, so each cell stops
                # at the first corner that cannot beat what it has.
                for c in range(m):
                    dx, dy = tx[c] - px, ty[c] - py
                    t2[c] = (dx * dx + dy * dy) * w[i]
                    via[c] = -1
                if whole or npart:
                    for c in range(m):
                        if not tfree[c]:
                            continue
                        if not whole:
                            hid = False
                            for k in range(npart):
                                if _hidden(shadow, i, partial[k], tx[c], ty[c]):
                                    hid = True
                                    break
                            if not hid:
                                continue
                        # Only a way shorter than what the cell has can change it.
                        g = tg[c]
                        d = math.sqrt((second[c] if do_marg else best[c]) / w[i])
                        for k in range(nv):
                            if rank[k] >= d:
                                break
                            v = cand[k]
                            dv = legs[i, v] + table[g, v]
                            if dv < d:
                                d = dv
                                via[c] = v
                        t2[c] = d * d * w[i] if via[c] >= 0 else np.inf
                        dist[c] = d
                for c in range(m):
                    if t2[c] < best[c]:
                        second[c] = best[c]
                        best[c] = t2[c]
                        lab[c] = i
                        wit[c] = via[c]
                        bestd[c] = dist[c]
                    elif t2[c] < second[c]:
                        second[c] = t2[c]
                worst = 0.0
                for c in range(m):
                    b = second[c] if do_marg else best[c]
                    if tfree[c] and b > worst:
                        worst = b
            c = -1
            for iy in range(y_lo, y_hi):
                for ix in range(x_lo, x_hi):
                    c += 1
                    i = lab[c]
                    if i < 0 or not tfree[c]:
                        continue
                    labels[iy, ix] = i
                    psi = density[iy, ix]
                    x, y, b = tx[c], ty[c], best[c]
                    sums[0, i] += psi
                    sums[1, i] += psi * x
                    sums[2, i] += psi * y
                    sums[3, i] += psi * b
                    if do_marg:
                        sums[4, i] += psi * (second[c] - b)
                    if do_mt:
                        sums[5, i] += psi * math.sqrt(b)
                    v = wit[c]
                    if v < 0:
                        # In sight: (2 t_i / v_i)(p_i − q)/‖p_i − q‖ = (2/v_i²)(p_i − q),
                        # summed as the mass and moments of the cells in sight (eq. 10's form).
                        sums[6, i] += psi
                        sums[7, i] += psi * x
                        sums[8, i] += psi * y
                    elif legs[i, v] > 0.0:
                        # Round corner v: ‖p_i − w_i‖ is the first leg; d / leg scales p_i − v.
                        # (A robot standing on the corner has no direction there: no term.)
                        f = psi * bestd[c] / legs[i, v]
                        sums[9, i] += f * (positions[i, 0] - verts[v, 0])
                        sums[10, i] += f * (positions[i, 1] - verts[v, 1])


@njit(cache=True)
def _adjacency(labels, N):
    adj = np.zeros((N, N), dtype=np.bool_)
    n = labels.shape[0]
    for iy in range(n):
        for ix in range(n):
            a = labels[iy, ix]
            if a < 0:
                continue
            if ix + 1 < n:
                b = labels[iy, ix + 1]
                if b >= 0 and b != a:
                    adj[a, b] = adj[b, a] = True
            if iy + 1 < n:
                b = labels[iy + 1, ix]
                if b >= 0 and b != a:
                    adj[a, b] = adj[b, a] = True
    return adj


def geodesic_partition(positions: np.ndarray, speeds: np.ndarray, density: np.ndarray,
                       free: FreeSpace, *, active: np.ndarray | None = None,
                       marginal: bool = False, mean_time: bool = False) -> CellStats:
    """The partition of ``density`` by free-space arrival times, and its per-robot integrals.

    Args and errors as :func:`~tocc_env.partition.partition`, with the world's
    :class:`~tocc_env.geometry.FreeSpace` in place of the side (its grid must match
    ``density``'s). Returns a :class:`~tocc_env.partition.CellStats` whose ``gradient`` (N, 2)
    is ``∂H_t/∂p_i``; ``labels`` are −1 outside free space and where no robot can reach;
    ``marginal`` is inf for a robot whose cell holds risk that no other robot can reach.
    Robots must stand in free space.
    """
    pos, spd, dens, h, act = _coerce(positions, speeds, density, free.side, active, False)
    n = dens.shape[0]
    if n != free.resolution:
        raise ValueError(f"density has {n}² cells but the free space's grid has "
                         f"{free.resolution}²")
    if not np.isfinite(pos).all():
        raise ValueError(_message(_BAD_POSITIONS))
    with np.errstate(divide="ignore", over="ignore"):
        if not ((spd > 0) & np.isfinite(spd) & np.isfinite(1.0 / (spd * spd))).all():
            raise ValueError(_message(_BAD_SPEEDS))
    if act.size and not act.any():
        raise ValueError(_message(_NO_ACTIVE))
    N = pos.shape[0]
    labels = np.empty((n, n), dtype=np.int32)
    sums = np.empty((_NS, N))
    _core(pos, spd, dens, h, free.centres, free.mask, free.edges, free.vertices, free.table,
          free.tile_minimum(_TILE), act, bool(marginal), bool(mean_time), labels, sums)
    dA = h * h
    mass = sums[0] * dA
    centroid = pos.copy()
    has = sums[0] > 0
    centroid[has, 0] = sums[1, has] / sums[0, has]
    centroid[has, 1] = sums[2, has] / sums[0, has]
    adj = _adjacency(labels, N)
    marg = None
    if marginal:
        marg = sums[4] * dA
        covering = np.flatnonzero(act) if act.size else np.arange(N)
        if covering.size == 1:   # H_t without the sole robot is infinite, as partition() says
            marg = np.zeros(N)
            marg[covering[0]] = np.inf
    w2 = (2.0 * dA) / (spd * spd)
    gradient = np.empty((N, 2))
    for k in range(2):
        gradient[:, k] = w2 * (pos[:, k] * sums[6] - sums[7 + k] + sums[9 + k])
    return CellStats(mass, centroid, sums[3] * dA, np.argwhere(np.triu(adj)).astype(np.int64),
                     adj, labels, marg, sums[5] * dA if mean_time else None, gradient)


def descent_points(stats: CellStats, positions: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """(N, 2) ``p_i − v_i² ∂H_t/∂p_i / (2 M_i)``: the point that eq. (10)'s form of the
    gradient puts in the centroid's place, so ``(2/v_i²) M_i (p_i − D_i) = ∂H_t/∂p_i``. It is
    the centroid where the whole cell is in sight; a controller that moves toward it descends
    H_t around obstacles. A robot's own position where its cell holds no risk."""
    out = np.array(positions, dtype=float)
    mass = stats.mass
    has = mass > 0
    scale = np.zeros_like(mass)
    scale[has] = np.asarray(speeds, dtype=float)[has] ** 2 / (2.0 * mass[has])
    out -= scale[:, None] * stats.gradient
    return out

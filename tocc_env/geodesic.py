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
sight of p, else ``min_v ‖p − v‖ + table[q, v]`` over the corners v in sight of p that a path
from p can bend at (where the line from p grazes the corner). Sight is tested by shadows: each
boundary edge that p faces from its free side hides the closed wedge behind it, three
half-planes in q (the edges seen from behind hide nothing more, and a closed wedge blocks a line
through two corners of an obstacle). The grid is cut into 8×8-cell tiles, laid out once per
world (:meth:`~tocc_env.geometry.FreeSpace.tiles`) so that every pass over a tile is a
branch-free loop that LLVM vectorises. Per tile, robots are tried in order of their
straight-line lower bound (geodesic ≥ Euclidean), and the search stops at the first whose
bound exceeds the tile's worst upper bound (second best with ``marginal``). It runs in two
phases: first each robot tried gives its exact times where in sight and upper bounds in its
shadow (round its most promising corner); then, with what each cell has nearly final, the ways
round are searched only where the straight line and the corners' bounds leave room, the corners
by their bound until none can beat what the cells have. Exact, and only the 2–4 robots near a
tile are computed. Cells outside free space, and cells no robot can reach (pieces of free space
without robots), belong to nobody: label −1, in no integral.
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
    CellStats,
    _coerce,
    _link,
    _message,
)

__all__ = ["cell_stats", "descent_points", "geodesic_partition", "kernel_arguments"]

# Robots nearer a corner than this (a fraction of the side) may bend their paths there whatever
# the angle (see _wraps).
_NEAR = 1e-3
# Cells per tile side: every pass over a tile costs its whole area, and a shadow's border or a
# cell's owners change within a few cells, so tiles half the convex kernel's side do least work.
_TILE = 8

# Accumulated fields: mass, Σψx, Σψy, cost, marginal, mean time; mass and Σψq of the cells in
# sight, and the gradient's sum over the cells round a corner.
_NS = 11


@njit(cache=True, inline="always")
def _wraps(px, py, vx, vy, corner, near):
    """Whether a shortest path from p may bend at this corner: only where the line from p
    grazes it, both walls at the corner on one side (else going straight to a point past the
    corner is shorter). Lines within about a milliradian of grazing, and robots within
    ``near`` of the corner, count as grazing: the test only ever drops corners that cannot
    serve."""
    ax, ay = vx - px, vy - py
    la = math.hypot(ax, ay)
    if la <= near:
        return True
    cx, cy = corner[0], corner[1]
    e0x, e0y, e1x, e1y = corner[2] - cx, corner[3] - cy, corner[4] - cx, corner[5] - cy
    s0 = (ax * e0y - ay * e0x) / (la * math.hypot(e0x, e0y))
    s1 = (ax * e1y - ay * e1x) / (la * math.hypot(e1x, e1y))
    return not ((s0 < -1e-3 and s1 > 1e-3) or (s0 > 1e-3 and s1 < -1e-3))


@njit(cache=True, _nrt=False)
def _facing(positions, act, edges, casts, verts, corners, near, shadow, nshadow, legs, seen,
            nseen):
    """Per active robot i: ``shadow[i, :nshadow[i]]`` the edges it faces from their free side,
    each as three half-planes ``(a, b, c)`` in q (beyond the edge: ``c + b·qy + a·qx > 0``;
    within the closed wedge of the rays to its ends: ``≥ 0``, twice) whose intersection is what
    the edge hides; ``legs[i, v]`` ‖p_i − v‖ for the corners in sight, inf for the others, and
    ``seen[i, :nseen[i]]`` those corners, in order (the tiles look at no others).

    A segment from p that leaves free space crosses first an edge that p faces, or one of its
    ends: so the edges seen from behind add nothing, and the wedges are closed, so that a line
    through two corners of an obstacle (its diagonal) is blocked. Tiles and cells are tested
    with the same expression, evaluated the same way, so their answers agree to the bit. Corners
    in sight that a path from p cannot bend at (:func:`_wraps`) count as out of sight."""
    V = verts.shape[0]
    for i in range(positions.shape[0]):
        nshadow[i] = nseen[i] = 0
        for v in range(V):
            legs[i, v] = np.inf
        if not act[i]:
            continue
        px, py = positions[i, 0], positions[i, 1]
        k = 0
        for e in range(edges.shape[0]):
            cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            if not casts[e] or (dx - cx) * (py - cy) - (dy - cy) * (px - cx) <= 0.0:
                continue
            shadow[i, k, 0] = dy - cy
            shadow[i, k, 1] = cx - dx
            shadow[i, k, 2] = (dx - cx) * cy - (dy - cy) * cx
            shadow[i, k, 3] = py - cy
            shadow[i, k, 4] = cx - px
            shadow[i, k, 5] = (cy - py) * px - (cx - px) * py
            shadow[i, k, 6] = dy - py
            shadow[i, k, 7] = px - dx
            shadow[i, k, 8] = (dx - px) * py - (dy - py) * px
            k += 1
        nshadow[i] = k
        for v in range(V):
            vx, vy = verts[v, 0], verts[v, 1]
            hid = False
            for j in range(k):
                s = shadow[i, j]
                hid |= ((s[2] + s[1] * vy) + s[0] * vx > 0.0
                        and (s[5] + s[4] * vy) + s[3] * vx >= 0.0
                        and (s[8] + s[7] * vy) + s[6] * vx >= 0.0)
            if not hid and _wraps(px, py, vx, vy, corners[v], near):
                legs[i, v] = math.hypot(vx - px, vy - py)
                seen[i, nseen[i]] = v
                nseen[i] += 1


@njit(cache=True, inline="always")
def _span(s, k, x0, x1, y0, y1):
    """(min, max) over the box [x0, x1] × [y0, y1] of half-plane k of shadow s, evaluated as
    the cells are (rounding is monotone: the bounds hold for every cell's value to the bit)."""
    a, b, c = s[k], s[k + 1], s[k + 2]
    lo = (c + min(b * y0, b * y1)) + min(a * x0, a * x1)
    hi = (c + max(b * y0, b * y1)) + max(a * x0, a * x1)
    return lo, hi


# Tile-local state, (fields, T²), a cell at c = row·T + column of its tile: every loop runs over
# the whole tile (the cells past the grid's edge are padding that nobody takes) on rows of these
# arrays taken before the loop, all float (an integer select, or a 2-d index in the loop, keeps
# LLVM from vectorising it). Fields: the best and second-best time², the owner (−1: nobody),
# upper bounds of the best and second-best time², the candidate robot's time² and upper bound,
# and the cells' ψ (their centres are read in place, from the tile's row of ``cells``).
_BEST, _SECOND, _OWNER, _UB, _UB2, _T2, _U, _PSI = range(8)
# Per robot tried on a tile (its slot), (fields, N, T²): whether each cell is in its shadow, its
# first corner there (−1: in sight) and its gradient term.
_HID, _VIA, _GX, _GY = range(4)


@njit(cache=True)
def _core(positions, speeds, density, cells, table, box, tmin, casts, edges, verts, corners,
          near, active, do_marg, do_mt, labels, sums, adj):
    N = positions.shape[0]
    E = edges.shape[0]
    V = verts.shape[0]
    act = np.ones(N, dtype=np.bool_) if active.size == 0 else active
    w = np.empty(N)
    for i in range(N):
        w[i] = 1.0 / (speeds[i] * speeds[i])
    shadow = np.empty((N, E, 9))
    nshadow = np.empty(N, dtype=np.int64)
    legs = np.empty((N, V))
    seen = np.empty((N, V), dtype=np.int64)
    nseen = np.empty(N, dtype=np.int64)
    _facing(positions, act, edges, casts, verts, corners, near, shadow, nshadow, legs, seen,
            nseen)
    sums[:] = 0.0
    T = _TILE
    f = np.empty((8, T * T))
    per = np.empty((4, N, T * T))
    # Per slot: its corners in sight by their bound over the tile.
    cand = np.empty((N, V), dtype=np.int64)
    rank = np.empty((N, V))
    nv = np.empty(N, dtype=np.int64)
    bound = np.empty(N)
    tried = np.empty(N, dtype=np.int64)
    partial = np.empty(E, dtype=np.int64)
    _sweep(positions, density, cells, table, box, tmin, verts, act, do_marg, do_mt, labels,
           sums, adj, w, shadow, nshadow, legs, seen, nseen, f, per, cand, rank, nv, bound,
           tried, partial)


# Without the runtime's reference counts: the sweep allocates nothing, and a count per view and
# inlined call (two atomic calls into the runtime each) would cost a sixth of the kernel.
@njit(cache=True, _nrt=False)
def _sweep(positions, density, cells, table, box, tmin, verts, act, do_marg, do_mt, labels,
           sums, adj, w, shadow, nshadow, legs, seen, nseen, f, per, cand, rank, nv, bound,
           tried, partial):
    """:func:`_core`'s pass over the tiles, with its scratch: labels, integrals and which
    robots' cells touch."""
    N = positions.shape[0]
    n = density.shape[0]
    T = _TILE
    nt = (n + T - 1) // T
    for t in range(nt * nt):
        y_lo = (t // nt) * T
        x_lo = (t % nt) * T
        rows, cols = min(T, n - y_lo), min(T, n - x_lo)
        cell = cells[t]
        _enter(f, cell, density, y_lo, x_lo, rows, cols)
        x0, x1, y0, y1 = box[t, 0], box[t, 1], box[t, 2], box[t, 3]
        ntried = 0
        if x0 <= x1:   # the tile has free cells
            for i in range(N):
                gx = max(x0 - positions[i, 0], 0.0, positions[i, 0] - x1)
                gy = max(y0 - positions[i, 1], 0.0, positions[i, 1] - y1)
                bound[i] = (gx * gx + gy * gy) * w[i] if act[i] else np.inf
        # First every robot's cells in sight, with upper bounds round a corner for the others,
        # so that when the ways round are searched, what each cell has is nearly final and
        # most of them stop at once.
        worst = np.inf
        while x0 <= x1:
            # The untried robot of least straight-line bound (ties to the lower index): the
            # search stops at the first that cannot beat the tile's worst time.
            i, b = -1, np.inf
            for j in range(N):
                if bound[j] < b:
                    i, b = j, bound[j]
            if i < 0 or b > worst:
                break
            bound[i] = np.inf
            tried[ntried] = i
            if _in_sight(i, ntried, t, positions[i, 0], positions[i, 1], w[i], worst, shadow,
                         nshadow[i], legs, seen, nseen, table, tmin, x0, x1, y0, y1, f, cell,
                         per, partial, rank, cand, nv):
                _merge(f, i)
                _bound(f)
                worst = _worst(f[_UB2] if do_marg else f[_UB])
                ntried += 1
        for j in range(ntried):
            if nv[j] > 0:
                i = tried[j]
                if _round(i, j, t, positions[i, 0], positions[i, 1], w[i], do_marg, legs, table,
                          f, cell, per, rank, cand, nv[j], verts):
                    _merge(f, i)
        owner = f[_OWNER]
        for r in range(rows):
            for k in range(cols):
                labels[y_lo + r, x_lo + k] = int(owner[r * T + k])
        if ntried:
            _touching(owner, labels, y_lo, x_lo, rows, cols, adj)
        for j in range(ntried):
            _tile_sums(tried[j], j, f, cell, per, do_marg, do_mt, sums)


@njit(cache=True, inline="always")
def _touching(owner, labels, y_lo, x_lo, rows, cols, adj):
    """Robots whose cells are side by side, into adj: within the tile (only where two robots
    own cells of it), and across its left and upper borders (those tiles are labelled
    already), so every pair of neighbouring cells once."""
    T = _TILE
    lo, hi = np.inf, -1.0
    for c in range(T * T):
        o = owner[c]
        hi = max(hi, o)
        lo = min(lo, o if o >= 0.0 else np.inf)
    if lo < hi:
        for r in range(rows):
            for k in range(cols):
                a = int(owner[r * T + k])
                if k + 1 < cols:
                    _touch(adj, a, int(owner[r * T + k + 1]))
                if r + 1 < rows:
                    _touch(adj, a, int(owner[(r + 1) * T + k]))
    if x_lo > 0:
        for r in range(rows):
            _touch(adj, labels[y_lo + r, x_lo], labels[y_lo + r, x_lo - 1])
    if y_lo > 0:
        for k in range(cols):
            _touch(adj, labels[y_lo, x_lo + k], labels[y_lo - 1, x_lo + k])


@njit(cache=True, inline="always")
def _touch(adj, a, b):
    """Links robots a and b where both own their cells (−1: nobody) and they differ."""
    if a >= 0 and b >= 0 and a != b:
        _link(adj, a, b)


@njit(cache=True, inline="always")
def _enter(f, cells, density, y_lo, x_lo, rows, cols):
    """A tile's cells into the tile-local state: ψ, nobody's yet. Cells outside free space
    (and the padding) start at time 0: nobody takes them, and they never raise the tile's
    worst time."""
    T = _TILE
    start, psi = cells[2], f[_PSI]
    best, second, owner, ub, ub2 = f[_BEST], f[_SECOND], f[_OWNER], f[_UB], f[_UB2]
    for c in range(T * T):
        best[c] = second[c] = ub[c] = ub2[c] = start[c]
        owner[c] = -1.0
    if rows < T or cols < T:   # the padding has no risk
        for c in range(T * T):
            psi[c] = 0.0
    for r in range(rows):
        row = density[y_lo + r]
        for k in range(cols):
            psi[r * T + k] = row[x_lo + k]


@njit(cache=True, inline="always")
def _merge(f, i):
    """Robot i's times² into the best two; it owns the cells it is first at (ties go to the
    lower index, as in :func:`~tocc_env.partition.partition`, whatever the order robots are
    tried in)."""
    t2, best, second, owner = f[_T2], f[_BEST], f[_SECOND], f[_OWNER]
    s = float(i)
    for c in range(_TILE * _TILE):
        tc, b, sc, o = t2[c], best[c], second[c], owner[c]
        take = (tc < b) | ((tc == b) & (s < o))
        second[c] = b if take else min(sc, tc)
        best[c] = tc if take else b
        owner[c] = s if take else o


@njit(cache=True, inline="always")
def _bound(f):
    """The candidate's upper bounds into the best two upper bounds."""
    u, best, second = f[_U], f[_UB], f[_UB2]
    for c in range(_TILE * _TILE):
        uc, b, sc = u[c], best[c], second[c]
        take = uc < b
        second[c] = b if take else min(sc, uc)
        best[c] = uc if take else b


@njit(cache=True, inline="always")
def _worst(times):
    """The largest of a tile's ``times`` (≥ 0, never NaN), in four lanes: LLVM keeps a single
    running maximum scalar, as it must for a sum."""
    a0 = a1 = a2 = a3 = 0.0
    for c in range(0, _TILE * _TILE, 4):
        a0 = max(a0, times[c])
        a1 = max(a1, times[c + 1])
        a2 = max(a2, times[c + 2])
        a3 = max(a3, times[c + 3])
    return max(max(a0, a1), max(a2, a3))


@njit(cache=True, inline="always")
def _in_sight(i, slot, t, px, py, wi, worst, shadow, ns, legs, seen, nseen, table, tmin, x0, x1,
              y0, y1, f, cell, per, partial, rank, cand, nv):
    """Robot i's times² over tile t where in sight into f[_T2] (inf in its shadow, marked in its
    slot), upper bounds of them everywhere into f[_U] (round its nearest corner in shadow), its
    corners in sight by their bound into cand/rank[slot]. False where it can change nothing:
    the whole tile in shadow, farther round than the tile's worst time."""
    s = shadow[i]
    whole = False
    npart = 0
    for e in range(ns):
        # Most shadows miss the tile, most of them already on the edge's own line.
        l0, h0 = _span(s[e], 0, x0, x1, y0, y1)
        if h0 <= 0.0:
            continue
        l1, h1 = _span(s[e], 3, x0, x1, y0, y1)
        if h1 < 0.0:
            continue
        l2, h2 = _span(s[e], 6, x0, x1, y0, y1)
        if h2 < 0.0:
            continue
        if l0 > 0.0 and l1 >= 0.0 and l2 >= 0.0:
            whole = True
            break
        partial[npart] = e
        npart += 1
    # The corners in sight, by their lower bound over the tile (insertion: a few dozen, no
    # allocation).
    m = 0
    if whole or npart:
        for q in range(nseen[i]):
            v = seen[i, q]
            lb = legs[i, v] + tmin[t, v]
            if lb < np.inf:
                j = m
                while j > 0 and rank[slot, j - 1] > lb:
                    rank[slot, j] = rank[slot, j - 1]
                    cand[slot, j] = cand[slot, j - 1]
                    j -= 1
                rank[slot, j] = lb
                cand[slot, j] = v
                m += 1
    nv[slot] = m if whole or npart else 0
    if whole and (m == 0 or rank[slot, 0] * rank[slot, 0] * wi > worst):
        return False
    t2, u, xs, ys = f[_T2], f[_U], cell[0], cell[1]
    h, via, gx, gy = per[_HID, slot], per[_VIA, slot], per[_GX, slot], per[_GY, slot]
    hw = 1.0 if whole else 0.0
    for c in range(_TILE * _TILE):
        dx, dy = xs[c] - px, ys[c] - py
        t2[c] = (dx * dx + dy * dy) * wi
        h[c] = hw
        via[c] = -1.0
        gx[c] = gy[c] = 0.0
    for j in range(npart):
        e = partial[j]
        a0, b0, c0 = s[e, 0], s[e, 1], s[e, 2]
        a1, b1, c1 = s[e, 3], s[e, 4], s[e, 5]
        a2, b2, c2 = s[e, 6], s[e, 7], s[e, 8]
        for c in range(_TILE * _TILE):
            x, y = xs[c], ys[c]
            inside = (((c0 + b0 * y) + a0 * x > 0.0) & ((c1 + b1 * y) + a1 * x >= 0.0)
                      & ((c2 + b2 * y) + a2 * x >= 0.0))
            # An OR of 0/1 in arithmetic: a select of the old value would compile to a masked
            # store, several times slower on AMD cores.
            hc, hit = h[c], 1.0 if inside else 0.0
            h[c] = hc + hit - hc * hit
    v = cand[slot, 0] if m else 0
    lv = legs[i, v] if m else np.inf
    tv = table[v, t] if m else xs   # no way round: the cells in shadow are out of reach
    for c in range(_TILE * _TILE):
        d = lv + tv[c]
        shaded, tc = h[c] > 0.0, t2[c]
        u[c] = d * d * wi if shaded else tc
        t2[c] = np.inf if shaded else tc
    return True


@njit(cache=True, inline="always")
def _round(i, slot, t, px, py, wi, do_marg, legs, table, f, cell, per, rank, cand, nv, verts):
    """Robot i's times² round a corner over its cells in shadow of tile t into f[_T2] (inf
    where it cannot beat what the cell has, and in sight), with first corners and gradient
    terms; False where it beats no cell. A cell that neither the least bound nor the straight
    line lets beat what it has keeps it; the others try the corners by their bound, all at once
    (branch-free loops over the tile, one per corner), until the next bound beats none."""
    t2, best, xs, ys = f[_T2], f[_U], cell[0], cell[1]
    h, via, gx, gy = per[_HID, slot], per[_VIA, slot], per[_GX, slot], per[_GY, slot]
    cut = f[_SECOND] if do_marg else f[_BEST]
    least = rank[slot, 0] * rank[slot, 0] * wi
    for c in range(_TILE * _TILE):
        dx, dy, cc = xs[c] - px, ys[c] - py, cut[c]
        open_ = (h[c] > 0.0) & (cc > max(least, (dx * dx + dy * dy) * wi))
        best[c] = cc if open_ else 0.0   # a time² to beat; 0: none
        t2[c] = -1.0                         # the corner that beats it
    top = _worst(best)
    tried = 0
    # A select of an array's old value would compile to a masked store, several times slower on
    # AMD cores: the times to beat go back and forth between two rows (f[_UB] is free once
    # every robot's bounds are in), and the corner numbers, small integers, blend exactly.
    other = f[_UB]
    while tried < nv and rank[slot, tried] * rank[slot, tried] * wi < top:
        v = cand[slot, tried]
        lv, tv, fv = legs[i, v], table[v, t], float(v)
        for c in range(_TILE * _TILE):
            dv = lv + tv[c]
            tc, bc, uc = dv * dv * wi, best[c], t2[c]
            take = tc < bc
            other[c] = tc if take else bc
            t2[c] = uc + (fv - uc) * (1.0 if take else 0.0)
        best, other = other, best
        top = _worst(best)
        tried += 1
    if tried == 0:
        return False
    for j in range(tried):
        # Round corner v: the first leg's direction, scaled by the distance. (A robot standing
        # on the corner has no direction there: no term.)
        v = cand[slot, j]
        lv, tv, fv = legs[i, v], table[v, t], float(v)
        ux = (px - verts[v, 0]) / lv if lv > 0.0 else 0.0
        uy = (py - verts[v, 1]) / lv if lv > 0.0 else 0.0
        for c in range(_TILE * _TILE):
            # One corner per cell, onto the zeros _in_sight left: a sum, not a select of the
            # old value (a masked store).
            mine, d = t2[c] == fv, lv + tv[c]
            gx[c] += d * ux if mine else 0.0
            gy[c] += d * uy if mine else 0.0
    for c in range(_TILE * _TILE):
        u, b = t2[c], best[c]
        via[c] = u   # the corner, or −1 as _in_sight left it (in sight, or no corner beats it)
        t2[c] = b if u >= 0.0 else np.inf
    return True


# Reassociation lets LLVM vectorise these sums, contraction fuses their multiply-adds: nothing
# here decides a label, so it changes integrals in the last bits only, the same on every call.
@njit(cache=True, fastmath={"reassoc", "contract"}, _nrt=False)
def _tile_sums(i, slot, f, cell, per, do_marg, do_mt, sums):
    """Adds to sums[:, i] robot i's integrals over its cells of the tile (it has ``slot``)."""
    owner, psis, best, second, xs, ys = f[_OWNER], f[_PSI], f[_BEST], f[_SECOND], cell[0], cell[1]
    via, gxs, gys = per[_VIA, slot], per[_GX, slot], per[_GY, slot]
    s = float(i)
    m = sx = sy = cs = mg = mt = sm = smx = smy = gx = gy = 0.0
    for c in range(_TILE * _TILE):
        mine = owner[c] == s
        pc, bc, sc = psis[c], best[c], second[c]
        psi = pc if mine else 0.0
        b = bc if mine else 0.0   # another robot's time may be inf (0·inf)
        x, y = xs[c], ys[c]
        m += psi
        sx += psi * x
        sy += psi * y
        cs += psi * b
        if do_marg:
            mg += psi * (sc - b if mine else 0.0)
        if do_mt:
            mt += psi * math.sqrt(b)
        # In sight: (2 t_i / v_i)(p_i − q)/‖p_i − q‖ = (2/v_i²)(p_i − q), summed as the mass
        # and moments of the cells in sight (eq. 10's form); round a corner, the first leg's
        # direction scaled by the distance.
        ps = psi if via[c] < 0.0 else 0.0
        sm += ps
        smx += ps * x
        smy += ps * y
        gx += psi * gxs[c]
        gy += psi * gys[c]
    for k, value in enumerate((m, sx, sy, cs, mg, mt, sm, smx, smy, gx, gy)):
        sums[k, i] += value


@njit(cache=True)
def _check(positions, speeds, active):
    """The error code (partition's) of robots the kernel cannot take, 0 where it can."""
    for i in range(positions.shape[0]):
        if not (np.isfinite(positions[i, 0]) and np.isfinite(positions[i, 1])):
            return _BAD_POSITIONS
    for i in range(speeds.shape[0]):
        v = speeds[i]
        if not (v > 0.0 and np.isfinite(v) and np.isfinite(1.0 / (v * v))):
            return _BAD_SPEEDS
    if active.size and not active.any():
        return _NO_ACTIVE
    return 0


@njit(cache=True)
def _partition(positions, speeds, density, cells, table, box, tmin, casts, edges, verts,
               corners, near, active, do_marg, do_mt, labels, dA):
    """:func:`geodesic_partition` in one compiled call: the checks, the kernel and the
    integrals it reports (a call into compiled code costs microseconds per argument)."""
    N = positions.shape[0]
    sums = np.zeros((_NS, N))
    code = _check(positions, speeds, active)
    if code:
        return code, sums, positions.copy(), np.zeros((N, N), dtype=np.bool_), \
            np.zeros((0, 2), dtype=np.int64), np.zeros((N, 2))
    adj = np.zeros((N, N), dtype=np.bool_)
    _core(positions, speeds, density, cells, table, box, tmin, casts, edges, verts, corners,
          near, active, do_marg, do_mt, labels, sums, adj)
    centroid = positions.copy()
    gradient = np.empty((N, 2))
    for i in range(N):
        if sums[0, i] > 0:
            centroid[i, 0] = sums[1, i] / sums[0, i]
            centroid[i, 1] = sums[2, i] / sums[0, i]
        w2 = (2.0 * dA) / (speeds[i] * speeds[i])
        for k in range(2):
            gradient[i, k] = w2 * (positions[i, k] * sums[6, i] - sums[7 + k, i] + sums[9 + k, i])
    for k in range(6):
        for i in range(N):
            sums[k, i] *= dA
    npairs = 0
    for i in range(N):
        for j in range(i + 1, N):
            npairs += adj[i, j]
    pairs = np.empty((npairs, 2), dtype=np.int64)
    k = 0
    for i in range(N):
        for j in range(i + 1, N):
            if adj[i, j]:
                pairs[k, 0], pairs[k, 1] = i, j
                k += 1
    return code, sums, centroid, adj, pairs, gradient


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
    labels = np.empty((n, n), dtype=np.int32)
    code, sums, centroid, adj, pairs, gradient = _partition(
        pos, spd, dens, *kernel_arguments(free), act, bool(marginal), bool(mean_time), labels,
        h * h)
    return cell_stats(code, sums, centroid, adj, pairs, gradient, labels, act, marginal,
                      mean_time)


def kernel_arguments(free: FreeSpace) -> tuple:
    """What the compiled kernel reads of a world, between ψ and ``active``: for a compiled
    caller that runs the kernel itself (:class:`~tocc_env.simulation.CoverageSim`)."""
    box, tmin, table, cells = free.tiles(_TILE)
    return (cells, table, box, tmin, free.casts, free.edges, free.vertices, free.corners,
            _NEAR * free.side)


def cell_stats(code: int, sums: np.ndarray, centroid: np.ndarray, adj: np.ndarray,
               pairs: np.ndarray, gradient: np.ndarray, labels: np.ndarray, act: np.ndarray,
               marginal: bool, mean_time: bool) -> CellStats:
    """The kernel's outputs as :class:`~tocc_env.partition.CellStats`, or its error."""
    if code:
        raise ValueError(_message(code))
    marg = None
    if marginal:
        marg = sums[4]
        covering = np.flatnonzero(act) if act.size else np.arange(len(centroid))
        if covering.size == 1:   # H_t without the sole robot is infinite, as partition() says
            marg = np.zeros(len(centroid))
            marg[covering[0]] = np.inf
    return CellStats(sums[0], centroid, sums[3], pairs, adj, labels, marg,
                     sums[5] if mean_time else None, gradient)


def descent_points(stats: CellStats, positions: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """(N, 2) ``p_i − v_i² ∂H_t/∂p_i / (2 M_i)``: the point that eq. (10)'s form of the
    gradient puts in the centroid's place, so ``(2/v_i²) M_i (p_i − D_i) = ∂H_t/∂p_i``. It is
    the centroid where the whole cell is in sight; a controller that moves toward it descends
    H_t around obstacles. A robot's own position where its cell holds no risk."""
    out = np.empty((len(stats.mass), 2))
    _descent(np.ascontiguousarray(positions, dtype=float),
             np.ascontiguousarray(speeds, dtype=float), stats.mass, stats.gradient, out)
    return out


@njit(cache=True)
def _descent(positions, speeds, mass, gradient, out):
    for i in range(positions.shape[0]):
        m = mass[i]
        scale = speeds[i] * speeds[i] / (2.0 * m) if m > 0 else 0.0
        for k in range(2):
            out[i, k] = positions[i, k] - scale * gradient[i, k]

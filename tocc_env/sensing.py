"""Range-limited generalized Voronoi cells: what each robot can know of its own cell.

A robot senses ψ only within ``sensing_radius`` of itself and hears only the active robots within
``comm_radius``. Its cell is the r-limited Voronoi cell of Cortés, Martínez and Bullo (2005), with
speeds, computed from the robots it hears:

    heard(i) = { j ≠ i : j active, ‖p_j − p_i‖ ≤ comm_radius },
    L_i = { grid cells q : ‖q − p_i‖ ≤ sensing_radius, t_i(q) ≤ t_j(q) for every j ∈ heard(i) }.

Grid, times and ties are those of :mod:`tocc_env.partition`: ``density[iy, ix]`` at cell centres
``((ix + 0.5)·h, (iy + 0.5)·h)``, ``h = side/n``; squared times ``((qx−px)*(qx−px) +
(qy−py)*(qy−py)) * w`` with ``w = 1/v²``, ties to the lowest robot index. Distances are compared
squared, as computed: a cell is in the sensing disk when ``(qx−px)*(qx−px) + (qy−py)*(qy−py) <=
r*r``, and j is heard when ``(xj−xi)*(xj−xi) + (yj−yi)*(yj−yi) <= r*r`` (so hearing is symmetric).
With both radii infinite every L_i is the partition's V_i; with only the communication radius
infinite, ``L_i = V_i ∩ disk``.

* :func:`limited_cells` — per robot the mass, centroid and time cost of L_i, the mass of its whole
  sensing disk, its limited-Voronoi neighbours and whom it hears.
* :func:`_limited_core` — the compiled kernel behind it, writing into preallocated arrays without
  checks, for the simulator's every step.
* :func:`limited_mask` — the cells of one robot's L_i, for masking its risk patch and rendering.

Locality, by construction: robot i's outputs are computed from its own position and speed, those
of the robots it hears, and ψ on the cells of its sensing disk, in an order fixed by ``p_i`` and the
radius alone. Whatever happens elsewhere — a robot it does not hear moving, ψ changing outside its
disk — leaves them bit-identical.

How the kernel works: per active robot only the box of rows and columns that can hold a cell of
its sensing disk is visited (found exactly, :func:`_span`). The box is cut into blocks of
``_BAND`` rows by ``_SEG`` columns. A block with no cell centre in the disk is skipped; in the
others the robots of {i} ∪ heard(i) that cannot be fastest anywhere in the block are dropped, by
bounds that never change a label (:func:`_prune`). Where i is not among those left, no cell of
the block is i's and none is labelled; else the block's cells are labelled by a robot-by-robot
minimum loop. One vectorised pass over the box sums ψ, the moments and the cost over i's cells;
the neighbours are the owners of the cells that border i's cell, found row by row from the runs of
i's cells, at a cost of about its perimeter (:func:`_neighbours`). Each stage is one compiled call
per robot; memory is O(N² + box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np
from numba import njit

from tocc_env.partition import (
    _BAD_DENSITY,
    _BAD_POSITIONS,
    _BAD_SPEEDS,
    _FMAX,
    _MARGIN,
    _OK,
    _U,
    _coerce,
    _message,
)

__all__ = ["LimitedCells", "limited_cells", "limited_mask"]

_BAND = 8  # rows per pruning block
_SEG = 16  # columns per pruning block: few robots survive in it, yet its rows vectorise
# Scratch labels besides robot indices: a disk cell in a block where robot i is beaten everywhere
# (its owner is found only if it borders i's cell), and a cell of the box outside the disk.
_ELSEWHERE = -2
_OUTSIDE = -1


@dataclass(frozen=True, slots=True)
class LimitedCells:
    """Per-robot integrals over the robots' range-limited generalized Voronoi cells L_i.

    Attributes:
        mass: (N,) ``M_i = Σ_{q∈L_i} ψ(q) h²``.
        centroid: (N, 2) ``C_i = Σ_{q∈L_i} q ψ(q) / Σ ψ``; the robot's own position where
            ``M_i = 0`` (inactive robots included), as in :class:`~tocc_env.partition.CellStats`.
        cost: (N,) ``Σ_{q∈L_i} t_i(q)² ψ(q) h²``.
        disk_mass: (N,) ``Σ ψ h²`` over the grid cells of the sensing disk (all the robot senses).
        adjacency: (N, N) bool, i's view: ``adjacency[i, j]`` when j is heard by i and a cell of
            L_i shares a grid edge with a disk cell whose fastest robot among {i} ∪ heard(i) is j.
            Not symmetric in general; False diagonal.
        heard: (N, N) bool, ``heard[i, j]`` when i hears j (symmetric, False diagonal).

    Inactive robots have zero integrals, no neighbours, and hear and are heard by no one.
    """

    mass: np.ndarray
    centroid: np.ndarray
    cost: np.ndarray
    disk_mass: np.ndarray
    adjacency: np.ndarray
    heard: np.ndarray


# ---- numba kernel ------------------------------------------------------------------------------
@njit(cache=True)
def _clamp_index(f, lo, hi):
    """``int(f)`` clamped to [lo, hi]; NaN gives ``lo`` (the float is clamped before converting,
    as converting an out-of-range float to int is undefined)."""
    if f >= hi:
        return hi
    if f >= lo:
        return int(f)
    return lo


@njit(cache=True)
def _span(cs, n, h, p, r2):
    """Half-open range ``(lo, hi)`` of the indices ``k < n`` with ``(cs[k]−p)*(cs[k]−p) <= r2``
    as computed (``lo == hi`` when none), ``cs`` the increasing cell centres.

    Rounding keeps ``cs[k] − p`` non-decreasing in k, so the computed squares fall to their least
    at the last centre ≤ p or the next one, then rise: the range is contiguous. Its ends are first
    estimated from the geometry, then corrected a step at a time with the exact test, so the range
    is exact however far p lies (a bad estimate only costs steps).
    """
    # a: the last centre at or left of p (-1 if none).
    a = _clamp_index(np.floor(p / h - 0.5), -1, n - 1)
    while a + 1 < n and cs[a + 1] <= p:
        a += 1
    while a >= 0 and cs[a] > p:
        a -= 1
    if a >= 0 and (cs[a] - p) * (cs[a] - p) <= r2:
        m = a
    elif a + 1 < n and (cs[a + 1] - p) * (cs[a + 1] - p) <= r2:
        m = a + 1
    else:
        return 0, 0
    half = math.sqrt(r2)
    lo = _clamp_index(np.ceil((p - half) / h - 0.5), 0, m)
    while lo > 0 and (cs[lo - 1] - p) * (cs[lo - 1] - p) <= r2:
        lo -= 1
    while not (cs[lo] - p) * (cs[lo] - p) <= r2:
        lo += 1
    hi = _clamp_index(np.floor((p + half) / h - 0.5), m, n - 1)
    while hi < n - 1 and (cs[hi + 1] - p) * (cs[hi + 1] - p) <= r2:
        hi += 1
    while not (cs[hi] - p) * (cs[hi] - p) <= r2:
        hi -= 1
    return lo, hi + 1


@njit(cache=True)
def _beats(pa, qa, wa, ua, pb, qb, wb, ub, x0, x1, y0, y1):
    """Whether robot a (at (pa, qa), ``1/v² = wa``) is faster than robot b at every cell centre of
    the rectangle ``[x0, x1] × [y0, y1]`` by a margin; ``ua``, ``ub``: their worst-case squared
    times there.

    ``t_a² − t_b²`` is a quadratic in x plus one in y, so its maximum over the rectangle is at
    most, per axis, the larger end value plus ``max(0, w_b − w_a)·L²/4`` (L the side: the
    concave case's bulge over its chord). The test asks that bound to be below
    ``−_MARGIN·(u_a + u_b)``, which covers its own rounding and the labels' (a few ulps of each
    ``t²``, at most ``u``) many times over: then ``t_a² < t_b²`` holds as rounded at every cell,
    and dropping b changes no label (the argument of partition's ``_beats``). False for NaN or
    an infinite margin.
    """
    bulge = max(0.0, wb - wa) * 0.25
    gx = max(wa * ((x0 - pa) * (x0 - pa)) - wb * ((x0 - pb) * (x0 - pb)),
             wa * ((x1 - pa) * (x1 - pa)) - wb * ((x1 - pb) * (x1 - pb))) + bulge * (x1 - x0) ** 2
    gy = max(wa * ((y0 - qa) * (y0 - qa)) - wb * ((y0 - qb) * (y0 - qb)),
             wa * ((y1 - qa) * (y1 - qa)) - wb * ((y1 - qb) * (y1 - qb))) + bulge * (y1 - y0) ** 2
    return gx + gy < -_MARGIN * (ua + ub)


@njit(cache=True)
def _prune(cand, src, m, dst, rob, work, x0, x1, y0, y1):
    """Robots of ``cand[src, :m]`` that may be fastest at some cell centre of the rectangle
    ``[x0, x1] × [y0, y1]``, into ``cand[dst]`` in order (so ties still go to the lowest index;
    ``dst = src`` is allowed); returns how many. ``work`` (2N) is scratch.

    First by bounds: each uses the very operations of the robot's cell times, on coordinates at
    least as near (far) as any cell's, and rounding is monotone, so the lower bound is ≤ and the
    upper ≥ its computed time at every cell; a robot whose lower bound exceeds another's upper
    bound is slower at every cell, as computed. Then those that the robot of least worst-case
    time beats everywhere by a margin (:func:`_beats`): most of what the bounds keep but that
    owns nothing there. Neither changes a label.
    """
    N = rob.shape[1]
    thr = np.inf
    best = 0
    for k in range(m):
        j = cand[src, k]
        pj = rob[0, j]
        qj = rob[1, j]
        dxl = max(x0 - pj, pj - x1, 0.0)
        dyl = max(y0 - qj, qj - y1, 0.0)
        dxu = max(pj - x0, x1 - pj)
        dyu = max(qj - y0, y1 - qj)
        work[k] = (dxl * dxl + dyl * dyl) * rob[2, j]
        ub = (dxu * dxu + dyu * dyu) * rob[2, j]
        work[N + k] = ub
        if ub < thr:
            thr = ub
            best = k
    b = cand[src, best]
    nk = 0
    for k in range(m):
        j = cand[src, k]
        if work[k] <= thr and (k == best or not _beats(
                rob[0, b], rob[1, b], rob[2, b], thr, rob[0, j], rob[1, j], rob[2, j],
                work[N + k], x0, x1, y0, y1)):
            cand[dst, nk] = j
            nk += 1
    return nk


@njit(cache=True)
def _label_box(i, cand, m, rob, cs, rs2, ylo, yhi, xlo, xhi, lab, work, bx, by, bt, blab):
    """Label robot i's disk box ``lab[r, c]`` (grid cell ``(ylo + r, xlo + c)``) block by block
    among ``cand[0, :m]``, sorted {i} ∪ heard(i).

    Cells outside the sensing disk get ``_OUTSIDE``; in a block where i is beaten everywhere the
    disk's cells get ``_ELSEWHERE`` (their owners matter only next to i's cells, and are found
    then); elsewhere each gets its fastest robot. Every block is processed ``_SEG`` columns wide,
    the vectoriser's best trip count (``lab`` and ``cs`` extend past the box and the grid for it;
    those columns are garbage). ``cand[1]``, ``work`` (2N), ``bx``, ``by``, ``bt`` and ``blab``
    are scratch; ``rob`` is (x, y, 1/v²) by robot.
    """
    p = rob[0, i]
    q = rob[1, i]
    # _SEG, read at run time: as a compile-time trip count LLVM unrolls these loops into scalar
    # code instead of vectorising them (several times slower).
    seg = _U(blab.shape[0] // _BAND)
    for r0 in range(ylo, yhi, _BAND):
        r1 = min(r0 + _BAND, yhi)
        by0 = cs[r0]
        by1 = cs[r1 - 1]
        rb0 = _U(r0 - ylo)
        rb1 = _U(r1 - ylo)
        for c0 in range(xlo, xhi, _SEG):
            c1 = min(c0 + _SEG, xhi)
            bx0 = cs[c0]
            bx1 = cs[c1 - 1]
            x0 = _U(c0)
            cb = _U(c0 - xlo)
            # Bounds on the cells' squared distances from p_i, as computed (monotone rounding).
            dxl = max(bx0 - p, p - bx1, 0.0)
            dyl = max(by0 - q, q - by1, 0.0)
            if dxl * dxl + dyl * dyl > rs2:
                for r in range(rb0, rb1):
                    for c in range(seg):
                        lab[r, cb + c] = _OUTSIDE
                continue
            dxu = max(p - bx0, bx1 - p)
            dyu = max(q - by0, by1 - q)
            whole = dxu * dxu + dyu * dyu <= rs2  # every cell of the block in the disk
            nk = _prune(cand, 0, m, 1, rob, work, bx0, bx1, by0, by1)
            mine = False
            for k in range(nk):
                mine = mine or cand[1, k] == i
            if not mine or nk == 1:
                fill = i if mine else _ELSEWHERE
                for r in range(rb0, rb1):
                    for c in range(seg):
                        lab[r, cb + c] = fill
            else:
                # The block's cells in flat order, so each candidate's pass is one long loop.
                e = _U(0)
                for r in range(rb0, rb1):
                    y = cs[_U(ylo) + r]
                    for c in range(seg):
                        bx[e + c] = cs[x0 + c]
                        by[e + c] = y
                    e += seg
                k = cand[1, 0]
                pk = rob[0, k]
                qk = rob[1, k]
                wk = rob[2, k]
                for c in range(e):
                    dx = bx[c] - pk
                    dy = by[c] - qk
                    bt[c] = (dx * dx + dy * dy) * wk
                    blab[c] = k
                for t in range(1, nk):
                    k = cand[1, t]
                    pk = rob[0, k]
                    qk = rob[1, k]
                    wk = rob[2, k]
                    # Selects, not branches, so the loop vectorises; ties go to the first.
                    for c in range(e):
                        dx = bx[c] - pk
                        dy = by[c] - qk
                        tt = (dx * dx + dy * dy) * wk
                        lt = tt < bt[c]
                        bt[c] = tt if lt else bt[c]
                        blab[c] = k if lt else blab[c]
                e = _U(0)
                for r in range(rb0, rb1):
                    for c in range(seg):
                        lab[r, cb + c] = blab[e + c]
                    e += seg
            if not whole:
                # The disk test as the module states it (not under fastmath: a fused
                # multiply-add would move the disk's edge).
                for r in range(rb0, rb1):
                    dy = cs[_U(ylo) + r] - q
                    dy2 = dy * dy
                    for c in range(seg):
                        d = cs[x0 + c] - p
                        lab[r, cb + c] = lab[r, cb + c] if d * d + dy2 <= rs2 else _OUTSIDE


@njit(cache=True, fastmath={"reassoc", "contract"})
def _box_sums(i, lab, density, cs, ylo, xlo, nrow, ncol, p, q, wi, aux):
    """Σψ over the disk, and Σψ, Σψx, Σψy, Σψt² over robot i's cells, of a labelled disk box.

    Per box row r also i's cells: their count ``aux[r]``, first and last column
    ``aux[nrow + r]``, ``aux[2·nrow + r]`` (``ncol`` and −1 where none).

    Reassociation lets LLVM vectorise the sums (several partial sums per field), contraction fuses
    their multiply-adds. Labels and the disk are decided before, outside fastmath (a fused
    multiply-add would move the disk's edge), so this changes integrals in the last bits only,
    the same bits on every call (as partition's ``_tile_sums``).
    """
    dm = 0.0
    m = 0.0
    sx = 0.0
    sy = 0.0
    cost = 0.0
    y0 = _U(ylo)
    x0 = _U(xlo)
    for r in range(_U(nrow)):
        y = cs[y0 + r]
        dy = y - q
        dy2 = dy * dy
        rm = 0.0
        cnt = 0
        first = ncol
        last = -1
        for c in range(_U(ncol)):
            lb = lab[r, c]
            psi = density[y0 + r, x0 + c]
            x = cs[x0 + c]
            mine = lb == i
            dm += psi if lb != _OUTSIDE else 0.0
            f = psi if mine else 0.0
            rm += f
            sx += f * x
            d = x - p
            # The product is masked, not ψ: another robot's cell may be so far that t² is inf.
            cost = cost + psi * ((d * d + dy2) * wi) if mine else cost
            k = np.int64(c)
            cnt += 1 if mine else 0
            first = min(first, k if mine else ncol)
            last = max(last, k if mine else -1)
        m += rm
        sy += rm * y
        aux[r] = cnt
        aux[_U(nrow) + r] = first
        aux[_U(2 * nrow) + r] = last
    return dm, m, sx, sy, cost


@njit(cache=True)
def _neighbours(i, lab, aux, nrow, ncol, cand, m, rob, cs, ylo, xlo, adjacency):
    """Set ``adjacency[i, j]`` for the owners j of the disk cells that share an edge with one of
    i's; ``aux`` holds i's cells per box row (from :func:`_box_sums`), then scratch.

    Where i's cells in a row are one run of columns, and so in the row before, the cells that
    border them lie at the run's ends and where the runs differ: only those are looked at, so a
    robot costs about its cell's perimeter. Other rows are scanned between their first and last.
    """
    pend = 3 * nrow  # aux[pend:]: (row, column) of the cells next to one of i's, repeats allowed
    npend = pend
    for r in range(nrow):
        cnt = aux[r]
        a = aux[nrow + r]
        b = aux[2 * nrow + r]
        run = cnt > 0 and cnt == b - a + 1
        if run:
            if a > 0:
                aux[npend] = r
                aux[npend + 1] = a - 1
                npend += 2
            if b < ncol - 1:
                aux[npend] = r
                aux[npend + 1] = b + 1
                npend += 2
        elif cnt > 0:
            for c in range(max(a - 1, 0), min(b + 1, ncol - 1)):
                u = lab[r, c]
                v = lab[r, c + 1]
                if u != v and (u == i or v == i):
                    aux[npend] = r
                    aux[npend + 1] = c + 1 if u == i else c
                    npend += 2
        if r == 0:
            continue
        cnt1 = aux[r - 1]
        a1 = aux[nrow + r - 1]
        b1 = aux[2 * nrow + r - 1]
        if cnt == 0 and cnt1 == 0:
            continue
        run1 = cnt1 > 0 and cnt1 == b1 - a1 + 1
        if (cnt == 0 or run) and (cnt1 == 0 or run1):
            # i's cells of one row facing the other row's non-i cells: the part of one run
            # outside the other (all of it where the other row has none).
            for d in range(2):
                if d == 0:
                    n_own, oa, ob, n_oth, xa, xb, rr = cnt, a, b, cnt1, a1, b1, r - 1
                else:
                    n_own, oa, ob, n_oth, xa, xb, rr = cnt1, a1, b1, cnt, a, b, r
                if n_own == 0:
                    continue
                for s in range(1 if n_oth == 0 else 2):
                    lo = oa if s == 0 else max(oa, xb + 1)
                    hi = (ob if n_oth == 0 else min(ob, xa - 1)) if s == 0 else ob
                    for c in range(lo, hi + 1):
                        aux[npend] = rr
                        aux[npend + 1] = c
                        npend += 2
        else:
            for c in range(min(a, a1), max(b, b1) + 1):
                u = lab[r, c]
                v = lab[r - 1, c]
                if u != v and (u == i or v == i):
                    aux[npend] = r - 1 if u == i else r
                    aux[npend + 1] = c
                    npend += 2
    for e in range(pend, npend, 2):
        rr = aux[e]
        cc = aux[e + 1]
        v = lab[rr, cc]
        if v == _OUTSIDE:
            continue
        if v == _ELSEWHERE:
            # Its owner, as a full labelling finds it (i is beaten there, so not i); kept for
            # the cell's other edges.
            x = cs[xlo + cc]
            y = cs[ylo + rr]
            best = np.inf
            for k in range(m):
                j = cand[0, k]
                dx = x - rob[0, j]
                dy = y - rob[1, j]
                tt = (dx * dx + dy * dy) * rob[2, j]
                if k == 0 or tt < best:
                    best = tt
                    v = j
            lab[rr, cc] = v
        adjacency[i, v] = True


# Stages are separate functions, each called once per robot: written out in one function the
# same loops ran several times slower (the compiled loops of one large function are worse), and
# a call per block or per row would cost ~30 ns per array argument.
@njit(cache=True)
def _cells(i0, i1, rob, act, heard, cs, n, h, rs2, density, do_sums, mass, centroid, cost,
           disk_mass, adjacency, mask, do_mask):
    """Robots ``i0 … i1−1``: their outputs (with ``do_sums``) or L_i into ``mask`` (``do_mask``).

    Per robot: the box of rows and columns that can hold a disk cell, labelled among
    {i} ∪ heard(i) (outside the disk marked); the sums; the neighbours.
    """
    N = rob.shape[1]
    cand = np.empty((2, N), dtype=np.int64)
    work = np.empty(2 * N)
    # A block's cells in flat order: x, y, least time (separate arrays: rows of one 2-D array
    # vectorise worse) and fastest robot.
    bx = np.empty(_BAND * _SEG)
    by = np.empty(_BAND * _SEG)
    bt = np.empty(_BAND * _SEG)
    blab = np.empty(_BAND * _SEG, dtype=np.int64)
    # Scratch for one disk box, allocated at the first box and grown when one needs more: sized
    # for a disk of this radius (a few cells spare), it is grown at most where rounding makes a
    # box a little wider than its radius says.
    side_cells = min(n, int(min(2.0 * math.sqrt(rs2) / h, 2.0 * n)) + 4)
    lab = np.empty((0, 0), dtype=np.int64)
    aux = np.empty(0, dtype=np.int64)
    for i in range(i0, i1):
        for j in range(N):
            adjacency[i, j] = False
        p = rob[0, i]
        q = rob[1, i]
        mass[i] = 0.0
        cost[i] = 0.0
        disk_mass[i] = 0.0
        centroid[i, 0] = p
        centroid[i, 1] = q
        if not act[i]:
            continue
        # A cell's squared distance is at least either coordinate's square, as computed.
        ylo, yhi = _span(cs, n, h, q, rs2)
        xlo, xhi = _span(cs, n, h, p, rs2)
        nrow = yhi - ylo
        ncol = xhi - xlo
        if nrow <= 0 or ncol <= 0:
            continue  # no cell centre within range
        if nrow > lab.shape[0] or ncol + _SEG > lab.shape[1]:
            big = max(nrow, ncol, side_cells)
            lab = np.empty((big, big + _SEG), dtype=np.int64)
            aux = np.empty(3 * big + 6 * big * big, dtype=np.int64)
        m = 0
        for j in range(N):
            if j == i or heard[i, j]:
                cand[0, m] = j
                m += 1
        # Once for the box, so that its blocks and the neighbours' owners look at fewer.
        m = _prune(cand, 0, m, 0, rob, work, cs[xlo], cs[xhi - 1], cs[ylo], cs[yhi - 1])
        _label_box(i, cand, m, rob, cs, rs2, ylo, yhi, xlo, xhi, lab, work, bx, by, bt, blab)
        if do_mask:
            for r in range(nrow):
                for c in range(ncol):
                    mask[ylo + r, xlo + c] = lab[r, c] == i
        if not do_sums:
            continue
        dm, ms, sx, sy, cst = _box_sums(i, lab, density, cs, ylo, xlo, nrow, ncol, p, q,
                                        rob[2, i], aux)
        mass[i] = ms * h * h
        cost[i] = cst * h * h
        disk_mass[i] = dm * h * h
        if ms > 0.0:
            centroid[i, 0] = sx / ms
            centroid[i, 1] = sy / ms
        _neighbours(i, lab, aux, nrow, ncol, cand, m, rob, cs, ylo, xlo, adjacency)


@njit(cache=True)
def _setup(positions, speeds, h, n, comm_radius, active, heard):
    """(x, y, 1/v²) by robot, the active flags, the cell centres (``_SEG`` past the grid, for
    :func:`_label_box`), and ``heard`` (filled)."""
    N = positions.shape[0]
    rob = np.empty((3, N))
    act = np.empty(N, dtype=np.bool_)
    for i in range(N):
        rob[0, i] = positions[i, 0]
        rob[1, i] = positions[i, 1]
        rob[2, i] = 1.0 / (speeds[i] * speeds[i])
        act[i] = active.shape[0] == 0 or active[i]
    rc2 = comm_radius * comm_radius
    for i in range(N):
        heard[i, i] = False
        for j in range(i + 1, N):
            dx = rob[0, j] - rob[0, i]
            dy = rob[1, j] - rob[1, i]
            hit = act[i] and act[j] and dx * dx + dy * dy <= rc2
            heard[i, j] = hit
            heard[j, i] = hit
    cs = np.empty(n + _SEG)
    for k in range(n + _SEG):
        cs[k] = (k + 0.5) * h  # as partition computes them, so cells and times match bit for bit
    return rob, act, cs


@njit(cache=True)
def _limited_core(positions, speeds, density, h, sensing_radius, comm_radius, active, mass,
                  centroid, cost, disk_mass, adjacency, heard):
    """:func:`limited_cells`' kernel, unchecked: writes every output array (all of it).

    Args:
        positions: (N, 2) float64, finite. speeds: (N,) float64, ``v > 0`` with ``1/v²`` finite.
        density: (n, n) float64, finite and ≥ 0. h: cell side ``side/n``.
        sensing_radius, comm_radius: ≥ 0, ``inf`` for unlimited (not NaN).
        active: (N,) bool, or an empty bool array for "every robot active".
        mass, cost, disk_mass: (N,) float64; centroid: (N, 2) float64; adjacency, heard: (N, N)
            bool — the outputs, as in :class:`LimitedCells`.

    Nothing is validated: bad values give meaningless outputs, not errors.
    """
    n = density.shape[0]
    rob, act, cs = _setup(positions, speeds, h, n, comm_radius, active, heard)
    _cells(0, positions.shape[0], rob, act, heard, cs, n, h, sensing_radius * sensing_radius,
           density, True, mass, centroid, cost, disk_mass, adjacency,
           np.empty((0, 0), dtype=np.bool_), False)


@njit(cache=True)
def _mask_core(positions, speeds, n, h, sensing_radius, comm_radius, active, i, mask):
    """Write robot i's L_i into ``mask`` (n, n) bool (cleared first); unchecked."""
    N = positions.shape[0]
    heard = np.empty((N, N), dtype=np.bool_)
    rob, act, cs = _setup(positions, speeds, h, n, comm_radius, active, heard)
    for r in range(n):
        for c in range(n):
            mask[r, c] = False
    _cells(i, i + 1, rob, act, heard, cs, n, h, sensing_radius * sensing_radius,
           np.empty((0, 0)), False, np.empty(N), np.empty((N, 2)), np.empty(N), np.empty(N),
           np.empty((N, N), dtype=np.bool_), mask, True)


@njit(cache=True)
def _check_values(positions, speeds, density):
    """partition's error code for the first bad value (the kernel itself checks nothing)."""
    for i in range(positions.shape[0]):
        if not (abs(positions[i, 0]) <= _FMAX and abs(positions[i, 1]) <= _FMAX):
            return _BAD_POSITIONS
    for i in range(speeds.shape[0]):
        v = speeds[i]
        if not (v > 0.0 and v <= _FMAX and 1.0 / (v * v) <= _FMAX):
            return _BAD_SPEEDS
    # Bitwise and no early exit, so the scan vectorises (it is the entry point's largest cost).
    ok = True
    for r in range(density.shape[0]):
        for c in range(_U(density.shape[1])):
            x = density[r, c]
            ok &= (x >= 0.0) & (x <= _FMAX)
    return _OK if ok else _BAD_DENSITY


# ---- Python entry points -----------------------------------------------------------------------
def _radius(value: float | None, name: str) -> float:
    """A range as a float: ``None`` or ``inf`` for unlimited, else finite and ≥ 0."""
    if value is None:
        return math.inf
    if type(value) is not float and (isinstance(value, bool) or not isinstance(value, Real)):
        raise TypeError(f"{name} must be a real number of metres (math.inf or None: unlimited), "
                        f"got {value!r}")
    r = float(value)
    if not r >= 0.0:
        raise ValueError(f"{name} must be >= 0 m (math.inf or None: unlimited), got {r}")
    return r


def _checked(positions, speeds, density, side, sensing_radius, comm_radius, active):
    pos, spd, dens, h, act = _coerce(positions, speeds, density, side, active, False)
    rs = _radius(sensing_radius, "sensing_radius")
    rc = _radius(comm_radius, "comm_radius")
    code = _check_values(pos, spd, dens)
    if code != _OK:
        raise ValueError(_message(code))
    return pos, spd, dens, h, rs, rc, act


def limited_cells(positions: np.ndarray, speeds: np.ndarray, density: np.ndarray, side: float,
                  sensing_radius: float | None, comm_radius: float | None,
                  active: np.ndarray | None = None) -> LimitedCells:
    """Each robot's range-limited generalized Voronoi cell L_i and its integrals.

    Args:
        positions: (N, 2) robot positions, m (anywhere finite, inside Q or not).
        speeds: (N,) top speeds ``v_i > 0``, m/s.
        density: (n, n) risk density ``ψ ≥ 0`` on the grid's cell centres, ``density[iy, ix]``.
        side: edge of the square area ``Q = [0, side]²``, m.
        sensing_radius: a robot knows ψ within this distance, m (``math.inf`` or None: everywhere).
        comm_radius: a robot hears the active robots within this distance, m (``math.inf`` or
            None: all of them).
        active: (N,) bool; inactive robots (failed ones) get zero integrals and no neighbours, and
            are heard by no one. None: all active. No active robot at all is allowed (all zeros).

    Raises:
        ValueError: naming the argument when a shape or value is not allowed (a radius that is
            negative or NaN included); TypeError for a radius that is not a number.

    Cost: per active robot, its sensing disk's cells times the few robots it hears that can own
    them; with infinite radii that is the whole grid per robot, N times :func:`partition`'s work
    and slower (use it there only to check).
    """
    pos, spd, dens, h, rs, rc, act = _checked(positions, speeds, density, side, sensing_radius,
                                              comm_radius, active)
    N = pos.shape[0]
    mass = np.empty(N)
    centroid = np.empty((N, 2))
    cost = np.empty(N)
    disk_mass = np.empty(N)
    adjacency = np.empty((N, N), dtype=np.bool_)
    heard = np.empty((N, N), dtype=np.bool_)
    _limited_core(pos, spd, dens, h, rs, rc, act, mass, centroid, cost, disk_mass, adjacency,
                  heard)
    return LimitedCells(mass, centroid, cost, disk_mass, adjacency, heard)


def limited_mask(positions: np.ndarray, speeds: np.ndarray, density_shape: int | tuple[int, int],
                 side: float, sensing_radius: float | None, comm_radius: float | None, i: int,
                 active: np.ndarray | None = None) -> np.ndarray:
    """The grid cells of robot ``i``'s limited cell L_i: (n, n) bool, ``[iy, ix]``.

    ``density_shape``: the grid, ``n`` or ``(n, n)`` (the cells do not depend on ψ). Other
    arguments as in :func:`limited_cells`; all False for an inactive robot. The same cells, bit for
    bit, as those :func:`limited_cells` sums over.
    """
    def integer(v: object) -> bool:
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    try:
        shape = (density_shape,) * 2 if integer(density_shape) else tuple(density_shape)
    except TypeError:
        shape = ()
    if len(shape) != 2 or not all(map(integer, shape)) or shape[0] != shape[1] or shape[0] < 1:
        raise ValueError(f"density_shape must be n or (n, n) with an integer n >= 1, "
                         f"got {density_shape!r}")
    n = int(shape[0])
    # A 1×1 stand-in density: the shape checks need one, the cells never read it.
    pos, spd, _, _, rs, rc, act = _checked(positions, speeds, np.zeros((1, 1)), side,
                                           sensing_radius, comm_radius, active)
    N = pos.shape[0]
    if not integer(i) or not 0 <= i < N:
        raise ValueError(f"i must be a robot index in 0 … {N - 1}, got {i!r}")
    mask = np.empty((n, n), dtype=np.bool_)
    _mask_core(pos, spd, n, float(side) / n, rs, rc, act, int(i), mask)
    return mask

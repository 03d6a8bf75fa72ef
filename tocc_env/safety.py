"""Collisions between robots of radius r_i, and a control-barrier-function safety filter.

- :func:`separation`: how many pairs overlap (‖p_i − p_j‖ < r_i + r_j) and the smallest clearance
  ‖p_i − p_j‖ − (r_i + r_j), for the infos and the benchmarks.
- :class:`BarrierFilter`: the smallest change of a team's commands that keeps every pair at least
  r_i + r_j apart, for single integrators and (through their lookahead points) unicycles.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import numpy as np
import qpsolvers
import scipy.sparse as sp
from numba import njit

from tocc_env._validation import positive_finite

# Fixed OSQP settings, so that the same inputs give the same bits: cold starts and rho adapted on
# an iteration count (a time-based rule would make the iterates depend on the machine's load).
# Polishing (an active-set refinement) makes an answer exact to round-off when it succeeds; in a
# jammed crowd the active constraints are degenerate and it often fails, leaving ADMM's answer,
# off by up to eps_abs + eps_rel·‖Ax‖ ≈ 1.3e-4 m/s at 1e-5. Tighter eps did not help there: at
# 1e-7 and 1e-9 ADMM ran out of iterations on most crowded steps (30-ms solves).
_OSQP = {"eps_abs": 1e-5, "eps_rel": 1e-5, "polishing": True, "warm_starting": False,
         "adaptive_rho_interval": 25, "max_iter": 4000}
# So the QP is solved with its pair and speed rows tightened by this much (m/s), 7× the solver's
# error (over a 0.01 s step a mere 2e-5 m more clearance at γ = 0.5), and its answer checked
# against the true rows. Wall rows are not tightened: a robot on a wall, parallel to it, could not
# meet a tightened one (a unicycle cannot move sideways), and missing one by the solver's error
# only lets the wall push the robot by ~1e-6 m.
_TIGHTEN = 1e-3
# A row missed by less than this (m/s) is met: 5e-6 m over a 0.01 s step, inside the default
# margin's slack γ·margin = 5e-4 m.
_TOLERANCE = 5e-4
# The exact paths (nominal kept, closed form) check their constraints to round-off only, relative
# to each bound: a nominal at top speed sits on a polygon vertex, where cos·v may exceed v·cos by
# an ulp, and must not be sent to the solver for that.
_ROUND_OFF = 1e-12
# Weight of a violation (m/s) against a command change (m/s) in the fallback of an infeasible
# step. 100 makes violating 10× dearer than changing; 1e4 left OSQP short of convergence after
# 4000 iterations on a plain two-robot overlap, where 100 converged (polished) in ~550.
_SLACK_WEIGHT = 100.0


@njit(cache=True)
def _separation(pos, radii, cap):
    # Sweep along x: once dx − r_i − r_max is past both the best clearance so far and 0, no later
    # robot in x order can collide with robot i or beat that clearance. O(N log N) for spread
    # teams, O(N²) only for a crowd. One radius (radii of size 1) serves all. Returns count −1 for
    # a NaN / inf position or a negative / non-finite radius.
    n = pos.shape[0]
    one = radii.shape[0] == 1
    rmax = 0.0
    for r in radii:
        if not (0.0 <= r < np.inf):
            return -1, cap
        rmax = max(rmax, r)
    for i in range(n):
        if not (np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1])):
            return -1, cap
    order = np.argsort(pos[:, 0], kind="mergesort")
    count = 0
    best = cap
    for a in range(n):
        i = order[a]
        ri = radii[0] if one else radii[i]
        for b in range(a + 1, n):
            j = order[b]
            dx = pos[j, 0] - pos[i, 0]
            if dx - ri - rmax >= max(best, 0.0):
                break
            dy = pos[j, 1] - pos[i, 1]
            gap = math.sqrt(dx * dx + dy * dy) - (ri + (radii[0] if one else radii[j]))
            if gap < 0.0:
                count += 1
            best = min(best, gap)
    return count, best


def separation(positions: np.ndarray, radii: float | np.ndarray, *, cap: float = math.inf
               ) -> tuple[int, float]:
    """``(collisions, clearance)`` of a team: the number of pairs with ‖p_i − p_j‖ < r_i + r_j,
    and min over pairs of ‖p_i − p_j‖ − (r_i + r_j) (negative when some overlap), at most ``cap``.

    ``positions`` (N, 2), m; ``radii`` one radius for all or (N,), m. With fewer than two robots,
    or no pair closer than ``cap``, the clearance is ``cap``: pass a finite one (the square's
    diagonal, say) where the value must be a finite number, as in the infos.
    """
    pos = _points(positions, "positions", None, check=False)
    # Checked in the kernel: the checks' numpy calls cost more than the sweep for a small team.
    rad = np.asarray(radii, dtype=np.float64) if not isinstance(radii, (str, bytes)) else None
    if rad is None or rad.shape not in ((), (pos.shape[0],)):
        _radii(radii, pos.shape[0])
    rad = rad.reshape(-1)
    cap = float(cap)
    if math.isnan(cap):
        raise ValueError("cap must be a number (math.inf for none), got nan")
    count, best = _separation(pos, rad, cap)
    if count < 0:
        _points(positions, "positions", None)        # names what is wrong
        _radii(radii, pos.shape[0])
    return int(count), float(best)


class FilterResult(NamedTuple):
    """What :meth:`BarrierFilter.filter` returns.

    u: the safe commands (N, 2), m/s; rows of robots in no active pair are the nominal's, bit for
        bit. active_pairs: pairs close enough to enter the problem this step. solved: every
        conflict was solved exactly (``False``: some robots got a fallback, see the class doc).
        changed: some command differs from the nominal.
    """

    u: np.ndarray
    active_pairs: int
    solved: bool
    changed: bool


@njit(cache=True)
def _check(axle, u, side):
    # 1: a position is NaN/inf, 2: a command is, 3: a position is outside Q; 0: all fine.
    for i in range(axle.shape[0]):
        for c in range(2):
            if not np.isfinite(axle[i, c]):
                return 1
            if not np.isfinite(u[i, c]):
                return 2
            if side > 0.0 and not (0.0 <= axle[i, c] <= side):
                return 3
    return 0


@njit(cache=True)
def _screen(axle, headings, u, speeds, radii, lookahead, turn, period, gamma, side, drift_norm,
            unicycle, points, free, reach, clip, out):
    # Per robot: its point (the robot, or its lookahead point), free = how far the point can move
    # in a step relative to the common drift, reach = how far it can move at all (drift and a
    # wall's push included), clip = whether a wall can push it this step. A pair is active unless
    # even the worst commands keep γ·h ≥ the distance the two can close, i.e. h(t+Δ) ≥ (1 − γ)·h(t)
    # whatever they do. Writes the active pairs (i < j) into out and returns their count (which
    # may exceed out's rows: the caller retries with more).
    n = axle.shape[0]
    for i in range(n):
        if unicycle:
            points[i, 0] = axle[i, 0] + lookahead * math.cos(headings[i])
            points[i, 1] = axle[i, 1] + lookahead * math.sin(headings[i])
            # The actions' box |v| ≤ v_i, |ω| ≤ ω_max: p̃ moves at most √(v² + ℓ²ω²)·Δ (its
            # velocity turns, never stretches), the axle at most v_iΔ, the lever ℓ at ℓω_maxΔ.
            free[i] = math.sqrt(speeds[i] ** 2 + (lookahead * turn) ** 2) * period
            axle_move = speeds[i] * period + drift_norm
            reach[i] = axle_move + lookahead * turn * period
        else:
            points[i, 0] = axle[i, 0]
            points[i, 1] = axle[i, 1]
            free[i] = max(speeds[i], math.sqrt(u[i, 0] ** 2 + u[i, 1] ** 2)) * period
            axle_move = free[i] + drift_norm
            reach[i] = axle_move
        wall = math.inf
        if side > 0.0:
            wall = min(axle[i, 0], side - axle[i, 0], axle[i, 1], side - axle[i, 1])
        clip[i] = wall < axle_move * (1.0 + 1e-9) + 1e-12
    order = np.argsort(points[:, 0], kind="mergesort")
    rmax = radii.max()
    qmax = max(free.max(), reach.max())
    count = 0
    for a in range(n):
        i = order[a]
        limit = radii[i] + rmax + (max(free[i], reach[i]) + qmax) / gamma
        limit = limit * (1.0 + 1e-9) + 1e-12
        for b in range(a + 1, n):
            j = order[b]
            dx = points[j, 0] - points[i, 0]
            if dx >= limit:
                break
            dy = points[j, 1] - points[i, 1]
            gap = math.sqrt(dx * dx + dy * dy) - (radii[i] + radii[j])
            if clip[i] or clip[j]:
                close = reach[i] + reach[j]
            else:
                close = free[i] + free[j]
            if gamma * gap < close * (1.0 + 1e-9) + 1e-12:
                if count < out.shape[0]:
                    out[count, 0] = min(i, j)
                    out[count, 1] = max(i, j)
                count += 1
    return count


@njit(cache=True)
def _root(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _rows_hold(G, g, nrows, a, x0, x1, slack_rel, slack_abs):
    # Whether robot a's rows G·x ≤ g hold at x (to round-off, or to an absolute tolerance).
    for r in range(nrows[a]):
        if G[a, r, 0] * x0 + G[a, r, 1] * x1 > g[a, r] + slack_rel * (1.0 + abs(g[a, r])) \
                + slack_abs:
            return False
    return True


@njit(cache=True)
def _limit(unicycle, speed, side_speed, heading, x0, x1):
    # A command brought into its robot's speed set, where round-off left it a hair outside: the
    # disk ‖u‖ ≤ v_i (the polygon lies inside it), or the actions' box of a unicycle.
    if unicycle:
        c = math.cos(heading)
        s = math.sin(heading)
        f = c * x0 + s * x1
        w = -s * x0 + c * x1
        if abs(f) <= speed and abs(w) <= side_speed:
            return x0, x1                  # inside: untouched (the rotation would move bits)
        f = min(max(f, -speed), speed)
        w = min(max(w, -side_speed), side_speed)
        return f * c - w * s, f * s + w * c
    norm = math.sqrt(x0 * x0 + x1 * x1)
    if norm > speed:
        return x0 * (speed / norm), x1 * (speed / norm)
    return x0, x1


@njit(cache=True)
def _build(pairs, points, axle, u, headings, speeds, radii, lookahead, turn, period, gamma,
           margin, side, drift, drift_norm, unicycle, sides, clip, out):
    # The problem of one step over the robots in active pairs, and its exact solutions.
    # Groups: robots linked by active pairs (union-find; a group is named by its first robot).
    # Each robot gets its target ū_i and rows G·u ≤ g (speed set, walls; m/s), each pair its
    # row r̂·(u_i − u_j) ≥ c. A group whose targets meet all its rows keeps them; a single pair
    # whose half-plane projection meets its robots' rows takes it (exact: the projection solves
    # a relaxation of the QP and is feasible for it). Those are written into out (status 1);
    # the others are left to the solver (status 2).
    n = points.shape[0]
    count = pairs.shape[0]
    parent = np.arange(n)
    member = np.zeros(n, dtype=np.bool_)
    for k in range(count):
        a = _root(parent, pairs[k, 0])
        b = _root(parent, pairs[k, 1])
        member[pairs[k, 0]] = True
        member[pairs[k, 1]] = True
        if a != b:
            parent[max(a, b)] = min(a, b)
    local = np.full(n, -1)
    group_of_root = np.full(n, -1)
    m = 0
    groups = 0
    for i in range(n):
        if member[i]:
            local[i] = m
            m += 1
            r = _root(parent, i)
            if group_of_root[r] < 0:
                group_of_root[r] = groups
                groups += 1
    robots = np.empty(m, dtype=np.int64)
    gid = np.empty(m, dtype=np.int64)
    for i in range(n):
        if member[i]:
            robots[local[i]] = i
            gid[local[i]] = group_of_root[_root(parent, i)]
    width = 8 if unicycle else sides + 4
    G = np.zeros((m, width, 2))
    g = np.zeros((m, width))
    nrows = np.zeros(m, dtype=np.int64)
    target = np.zeros((m, 2))
    error = np.zeros(m)
    side_speed = lookahead * turn
    for a in range(m):
        i = robots[a]
        v = speeds[i]
        r = 0
        if unicycle:
            c = math.cos(headings[i])
            s = math.sin(headings[i])
            # The actions are clipped per component (unicycle_actions): the same box here.
            target[a, 0], target[a, 1] = _limit(True, v, side_speed, headings[i], u[i, 0],
                                                u[i, 1])
            for sign in (1.0, -1.0):
                G[a, r, 0] = sign * c
                G[a, r, 1] = sign * s
                g[a, r] = v
                G[a, r + 1, 0] = -sign * s
                G[a, r + 1, 1] = sign * c
                g[a, r + 1] = side_speed
                r += 2
            # How far p̃ may end from p̃ + uΔ + D: the arc (≤ Δ²‖u‖ω_max/2) and, where a wall can
            # push the axle, that push (its own arc error plus the drift it cannot cancel).
            half = period * period * turn / 2
            error[a] = half * math.sqrt(v * v + side_speed * side_speed)
            if clip[i]:
                error[a] += half * v + drift_norm
                for k in range(2):
                    # The axle's own move Δ·(fwd·u)·fwd stays in Q.
                    fk = c if k == 0 else s
                    G[a, r, 0] = fk * c
                    G[a, r, 1] = fk * s
                    g[a, r] = (side - axle[i, k]) / period
                    G[a, r + 1, 0] = -fk * c
                    G[a, r + 1, 1] = -fk * s
                    g[a, r + 1] = axle[i, k] / period
                    r += 2
        else:
            norm = math.sqrt(u[i, 0] ** 2 + u[i, 1] ** 2)
            scale = v / norm if norm > v else 1.0
            target[a, 0] = u[i, 0] * scale
            target[a, 1] = u[i, 1] * scale
            # The polygon has a vertex on the target's direction, so the target is admissible.
            phase = math.atan2(target[a, 1], target[a, 0]) if norm > 0 else 0.0
            inradius = v * math.cos(math.pi / sides)
            for k in range(sides):
                angle = phase + (2 * k + 1) * math.pi / sides
                G[a, r, 0] = math.cos(angle)
                G[a, r, 1] = math.sin(angle)
                g[a, r] = inradius
                r += 1
            if clip[i]:
                for k in range(2):
                    G[a, r, k] = 1.0
                    g[a, r] = (side - axle[i, k] - drift[k]) / period
                    G[a, r + 1, k] = -1.0
                    g[a, r + 1] = (axle[i, k] + drift[k]) / period
                    r += 2
        nrows[a] = r
    unit = np.zeros((count, 2))
    bound = np.zeros(count)
    pair_gid = np.empty(count, dtype=np.int64)
    for k in range(count):
        i = pairs[k, 0]
        j = pairs[k, 1]
        dx = points[i, 0] - points[j, 0]
        dy = points[i, 1] - points[j, 1]
        dist = math.sqrt(dx * dx + dy * dy)
        if dist > 0.0:
            unit[k, 0] = dx / dist
            unit[k, 1] = dy / dist
        else:
            unit[k, 0] = 1.0                       # coincident: any fixed direction
        gap = dist - radii[i] - radii[j]
        keep = margin + (error[local[i]] + error[local[j]]) / gamma
        bound[k] = -gamma * (gap - keep) / period
        pair_gid[k] = gid[local[i]]
    # Exact paths, group by group.
    ok = np.ones(groups, dtype=np.bool_)
    pairs_in = np.zeros(groups, dtype=np.int64)
    for a in range(m):
        if not _rows_hold(G, g, nrows, a, target[a, 0], target[a, 1], _ROUND_OFF, 0.0):
            ok[gid[a]] = False
    for k in range(count):
        pairs_in[pair_gid[k]] += 1
        a = local[pairs[k, 0]]
        b = local[pairs[k, 1]]
        rel = unit[k, 0] * (target[a, 0] - target[b, 0]) + unit[k, 1] * (target[a, 1] - target[b, 1])
        if rel < bound[k] - _ROUND_OFF * (1.0 + abs(bound[k])):
            ok[pair_gid[k]] = False
    x = target.copy()
    status = np.full(groups, 2, dtype=np.int64)
    for gr in range(groups):
        if ok[gr]:
            status[gr] = 1
    for k in range(count):
        gr = pair_gid[k]
        if ok[gr] or pairs_in[gr] != 1:
            continue
        a = local[pairs[k, 0]]
        b = local[pairs[k, 1]]
        rel = unit[k, 0] * (target[a, 0] - target[b, 0]) + unit[k, 1] * (target[a, 1] - target[b, 1])
        half = 0.5 * (bound[k] - rel)
        x[a, 0] = target[a, 0] + half * unit[k, 0]
        x[a, 1] = target[a, 1] + half * unit[k, 1]
        x[b, 0] = target[b, 0] - half * unit[k, 0]
        x[b, 1] = target[b, 1] - half * unit[k, 1]
        if _rows_hold(G, g, nrows, a, x[a, 0], x[a, 1], _ROUND_OFF, 0.0) and \
                _rows_hold(G, g, nrows, b, x[b, 0], x[b, 1], _ROUND_OFF, 0.0):
            status[gr] = 1
    changed = False
    for a in range(m):
        if status[gid[a]] == 1:
            i = robots[a]
            out[i, 0], out[i, 1] = _limit(unicycle, speeds[i], side_speed,
                                          headings[i] if unicycle else 0.0, x[a, 0], x[a, 1])
            changed = changed or out[i, 0] != u[i, 0] or out[i, 1] != u[i, 1]
    return robots, gid, pair_gid, status, target, G, g, nrows, unit, bound, changed


class BarrierFilter:
    """A control-barrier-function safety filter: the commands closest to the nominal ones that keep
    every pair of robots at least r_i + r_j apart.

    **Description.** Each control period Δ, every robot's point moves p_i' = p_i + u_iΔ + D, with
    the drift D (the disturbance's integral) the same for every robot, so each pair's relative
    motion r_ij' = r_ij + (u_i − u_j)Δ is exact. The barrier is the clearance
    h_ij = ‖r_ij‖ − (r_i + r_j) and, since ‖y‖ ≥ r̂·y for the unit vector r̂ = r_ij/‖r_ij‖,

        h_ij' ≥ h_ij + Δ·r̂·(u_i − u_j),

    so the *linear* constraint Δ·r̂·(u_i − u_j) ≥ −γ·(h_ij − m) guarantees h_ij' ≥ (1 − γ)·h_ij
    + γm at every step, not only in the continuous-time limit: a pair apart stays apart, and a pair
    that starts overlapping (h < 0) is asked to separate. The filter solves one QP per step,

        min Σ_i ‖u_i − ū_i‖²  subject to the pair constraints, speed limits and walls,

    over the robots in *active* pairs only: a pair is active when the worst commands within the
    speed limits could break h' ≥ (1 − γ)h within this step (clearance below about (v_i + v_j)Δ/γ,
    0.5 m for the paper's robots). Every other robot keeps its nominal command bit for bit. The QP
    falls apart into independent groups of robots linked by active pairs; a group whose nominal
    commands already satisfy its constraints, or a single pair whose half-plane projection (the
    closed form: each robot takes half the missing relative speed along ±r̂) meets every limit,
    is solved exactly without a solver, and the remaining groups go to one OSQP call
    (through qpsolvers; any qpsolvers solver may be named).

    This is the Robotarium's barrier certificate (Wang, Ames, Egerstedt 2017) made exact for a
    zero-order hold: the Robotarium bounds ḣ ≥ −γ_c·h³ on h = ‖r‖² − D² (D = r_i + r_j), valid
    as Δ → 0. The same one-step construction on that squared h (‖r + Δw‖² ≥ ‖r‖² + 2Δr·w) is
    also exact, but allows a closing speed smaller by (‖r‖ + D)/(2‖r‖) ≤ 1; the distance form
    turns an error of e metres per step into a margin of e/γ metres, and keeps a pair that
    overlaps feasible for longer (it asks γ·overlap of separation, not γ·(D² − ‖r‖²)).

    **Speed limits.** ‖u_i‖ ≤ v_i is not linear; a robot in the QP gets an inscribed regular
    polygon of ``polygon_sides`` sides with a vertex on its nominal's direction, so its nominal
    itself is always admissible (nominals above v_i are first scaled to v_i) and a corrected command
    loses at most 1 − cos(π/K) of the top speed (1.9 % at K = 16) in the directions between
    vertices. Robots outside the QP are not limited (the screening counts their actual speed).

    **Walls.** Positions are clipped to Q = [0, side]² after each move, which would break the
    exact relative motion; robots in the QP that a wall could reach this step get the constraints
    0 ≤ p + uΔ + D ≤ side (``drift`` is D), so they are never clipped. Holding still (u = −D/Δ)
    meets them, so they never make a step infeasible. Robots outside the QP may be clipped: the
    screening's reach already counts a wall's push (2‖D‖ more per pair).

    **Unicycles** (``lookahead`` ℓ and ``max_turn_rate`` ω_max given; pass ``headings``): the
    filter works on the lookahead points p̃ = p + ℓ(cos θ, sin θ) (:mod:`tocc_env.unicycle`), with
    radii r_i + ℓ (‖p̃ − p‖ = ℓ, so keeping the p̃ apart by r_i + r_j + 2ℓ keeps the axles apart by
    r_i + r_j), and ``u_nominal`` are their velocities (``lookahead_velocity``); map the result
    back with ``unicycle_actions``. A robot's speed set is then exactly linear: the rotated box
    |u·(cos θ, sin θ)| ≤ v_i, |u·(−sin θ, cos θ)| ≤ ℓω_max of the clipped actions. Over a step p̃
    moves by Δ·sinc(ωΔ/2)·R(ωΔ/2)·u, within Δ²·‖u‖·ω_max/2 of uΔ, and a unicycle cannot cancel a
    sideways drift at a wall; both errors (bounded per robot and per step) are added to the pair's
    margin, divided by γ, so the axles stay apart all the same. Walls constrain the axle's own move.

    **Solver.** OSQP (an ADMM method) is run with cold starts and fixed settings, its pair and
    speed rows tightened by 1e-3 m/s so that its tolerance (~1e-4 m/s, when polishing fails in a
    jammed crowd) cannot break the true rows, and every answer is checked against the true rows.
    OSQP 1.1.3 prints "Polishing not needed" when none of a problem's rows is active; the filter
    only calls it where the nominal breaks a row, so that should not show.

    **Failures.** A step can be infeasible (robots overlapping more than they can separate in one
    step, or boxed in by walls and each other) or the solver can fail. The groups concerned then
    hold still (u = −D/Δ; a unicycle stops) where that meets their rows, which it does whenever
    their pairs are apart, and otherwise get the commands that violate their rows least (a QP with
    weighted slacks; holding still if that fails too). The result says ``solved=False``: nothing
    is hidden or retried silently. Robots that start overlapping are pushed apart that way.

    **Cost.** Screening is one compiled sweep over the robots sorted by x (O(N log N) for a spread
    team). A step without an active pair costs about as much as the input checks (~15–30 µs); a
    step with one, solved exactly, ~0.1 ms; a solver call ~2–5 ms, most of it Python around OSQP's
    ~0.2 ms solve (qpsolvers, OSQP's setup, scipy's sparse constructors).

    **Use.** Call it once per control period, between the policy's commands and the motion, with
    that period's drift: the guarantee is for one zero-order-hold period of ``period`` seconds
    (with an action repeated over several periods, filter each one). A barrier filter changes
    commands, not goals: two robots exactly head on, or a symmetric crowd, can stop against each
    other for good (a deadlock); it is the nominal controller's job to go around.

    **Arguments.**
        speeds: top speed v_i of each robot, m/s (N,).
        radii: radius of each robot, m: one value or (N,).
        period: the control period Δ over which a command is held, s.
        gamma: the barrier's decay per step, 0 < γ ≤ 1: a pair's clearance may shrink by at most
            this fraction per step (0.5 by default; 1 lets robots close all of it at once).
        margin: extra clearance kept, m; the default 1e-3 absorbs solver tolerances (the
            unicycles' error bounds are added to it per pair).
        side: the side of Q = [0, side]², m (``None``: no walls, positions are never clipped).
        lookahead, max_turn_rate: ℓ (m) and ω_max (rad/s) for unicycles; ``None`` for single
            integrators.
        polygon_sides: sides of the speed-limit polygon (single integrators).
        solver: the qpsolvers solver for the groups without a closed form.

    Deterministic: the same inputs give the same bits (fixed solver settings, cold starts).
    """

    def __init__(self, speeds: np.ndarray, radii: float | np.ndarray, period: float, *,
                 gamma: float = 0.5, margin: float = 1e-3, side: float | None = None,
                 lookahead: float | None = None, max_turn_rate: float | None = None,
                 polygon_sides: int = 16, solver: str = "osqp") -> None:
        try:
            spd = np.array(speeds, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"speeds must be a sequence of top speeds (m/s), "
                            f"got {speeds!r}") from None
        if spd.ndim != 1 or spd.size == 0:
            raise ValueError(f"speeds must be a non-empty (N,) sequence of top speeds (m/s), "
                             f"got shape {spd.shape}")
        if not (np.isfinite(spd).all() and (spd > 0).all()):
            raise ValueError(f"speeds (top speeds v_i, m/s) must be finite and > 0, "
                             f"got {spd.tolist()}")
        self.speeds = spd
        self.n = spd.size
        self.radii = _radii(radii, self.n)
        self.period = positive_finite(period, "period")
        self.gamma = positive_finite(gamma, "gamma")
        if self.gamma > 1.0:
            raise ValueError(f"gamma must be in (0, 1] (the fraction of a pair's clearance that "
                             f"may go in one step), got {self.gamma}")
        self.margin = float(margin)
        if not (0.0 <= self.margin < math.inf):
            raise ValueError(f"margin must be finite and >= 0 (m), got {margin!r}")
        self.side = None if side is None else positive_finite(side, "side")
        if (lookahead is None) != (max_turn_rate is None):
            raise ValueError("unicycles need both lookahead (m) and max_turn_rate (rad/s); "
                             "single integrators neither")
        self.unicycle = lookahead is not None
        self.lookahead = positive_finite(lookahead, "lookahead") if self.unicycle else 0.0
        self.max_turn_rate = positive_finite(max_turn_rate, "max_turn_rate") if self.unicycle else 0.0
        if isinstance(polygon_sides, bool) or not isinstance(polygon_sides, (int, np.integer)) \
                or polygon_sides < 3:
            raise ValueError(f"polygon_sides must be an integer >= 3, got {polygon_sides!r}")
        self.polygon_sides = int(polygon_sides)
        if solver not in qpsolvers.available_solvers:
            raise ValueError(f"solver {solver!r} is not installed; qpsolvers has "
                             f"{sorted(qpsolvers.available_solvers)}")
        self.solver = solver
        self._settings = dict(_OSQP) if solver == "osqp" else {}
        # The points the barrier keeps apart: the robots, or their lookahead points.
        self._point_radii = self.radii + self.lookahead
        self._xy = np.empty((self.n, 2))
        self._free = np.empty(self.n)
        self._reach = np.empty(self.n)
        self._clip = np.empty(self.n, dtype=np.bool_)
        self._pairs = np.empty((4 * self.n, 2), dtype=np.int64)
        self._no_headings = np.zeros(self.n)

    def filter(self, positions: np.ndarray, u_nominal: np.ndarray, *,
               drift: np.ndarray | None = None, headings: np.ndarray | None = None
               ) -> FilterResult:
        """The safe commands for one control period (see the class doc).

        ``positions`` (N, 2), m (a unicycle's axle); ``u_nominal`` (N, 2), m/s (a unicycle's
        lookahead-point velocity); ``drift`` the common displacement D = ∫d over the period, (2,),
        m (``None``: 0); ``headings`` (N,), rad, for unicycles only.
        """
        pos = _points(positions, "positions", self.n, check=False)
        u = _points(u_nominal, "u_nominal", self.n, check=False)
        d = _ZERO_DRIFT if drift is None else _drift(drift)
        side = -1.0 if self.side is None else self.side
        code = _check(pos, u, side)
        if code:
            self._raise(code, pos)
        if self.unicycle:
            if headings is None:
                raise ValueError("a unicycle filter needs headings (N,), rad")
            th = _vector(headings, "headings", (self.n,))
        elif headings is not None:
            raise ValueError("headings are for unicycles: build the filter with lookahead and "
                             "max_turn_rate")
        else:
            th = self._no_headings
        dnorm = math.hypot(d[0], d[1])
        args = (pos, th, u, self.speeds, self._point_radii, self.lookahead, self.max_turn_rate,
                self.period, self.gamma, side, dnorm, self.unicycle, self._xy, self._free,
                self._reach, self._clip)
        count = _screen(*args, self._pairs)
        out = u.copy()
        if count == 0:
            return FilterResult(out, 0, True, False)
        if count > self._pairs.shape[0]:
            self._pairs = np.empty((2 * count, 2), dtype=np.int64)
            _screen(*args, self._pairs)
        problem = _build(self._pairs[:count], self._xy, pos, u, th, self.speeds,
                         self._point_radii, self.lookahead, self.max_turn_rate, self.period,
                         self.gamma, self.margin, side, d, dnorm, self.unicycle,
                         self.polygon_sides, self._clip, out)
        if not (problem[3] == 2).any():
            return FilterResult(out, count, True, problem[-1])
        solved = _Solver(self, problem[:-1], th, d).solve(out)
        return FilterResult(out, count, solved, not np.array_equal(out, u))

    def _raise(self, code: int, pos: np.ndarray) -> None:
        if code == 1:
            raise ValueError("positions contains NaN or inf")
        if code == 2:
            raise ValueError("u_nominal contains NaN or inf")
        outside = np.flatnonzero(((pos < 0) | (pos > self.side)).any(axis=1))
        raise ValueError(f"robots {outside.tolist()} are outside Q = [0, {self.side}]²: "
                         f"{pos[outside].tolist()}")


_ZERO_DRIFT = np.zeros(2)


class _Solver:
    """The groups of one step that no exact path solved: one QP for all of them, then fallbacks."""

    def __init__(self, f: BarrierFilter, problem: tuple, headings: np.ndarray,
                 drift: np.ndarray) -> None:
        self.f = f
        (self.robots, self.gid, self.pair_gid, self.status, self.target, self.G, self.g,
         self.nrows, self.unit, self.bound) = problem
        self.pairs = f._pairs[:len(self.bound)]
        self.headings = headings
        self.drift = drift
        self.local = {int(i): a for a, i in enumerate(self.robots)}

    def solve(self, out: np.ndarray) -> bool:
        groups = [int(k) for k in np.flatnonzero(self.status == 2)]
        items = [(np.flatnonzero(self.gid == k), np.flatnonzero(self.pair_gid == k))
                 for k in groups]
        joint = self._qp(items, soft=False)
        solved = True
        for k, (members, links) in enumerate(items):
            x = None if joint is None else self._limit(members, joint[k])
            if len(items) > 1 and (x is None or not self._feasible(members, links, x)):
                # The joint problem failed here: try this group alone before calling it unsolvable.
                alone = self._qp([(members, links)], soft=False)
                x = None if alone is None else self._limit(members, alone[0])
            if x is not None and self._feasible(members, links, x):
                self._write(members, x, out)
                continue
            solved = False
            # Holding still keeps every pair that is apart (h ≥ margin) as it is: safe, if stuck.
            # Only a group it does not satisfy (overlapping, or pinned) gets the least violation.
            x = self._hold(members)
            if not self._feasible(members, links, x):
                soft = self._qp([(members, links)], soft=True)
                if soft is not None:
                    x = self._limit(members, soft[0])
            self._write(members, x, out)
        return solved

    def _feasible(self, members, links, x) -> bool:
        for k, a in enumerate(members):
            if not _rows_hold(self.G, self.g, self.nrows, a, x[k, 0], x[k, 1], 0.0, _TOLERANCE):
                return False
        where = {int(a): k for k, a in enumerate(members)}
        for p in links:
            i, j = (where[self.local[int(r)]] for r in self.pairs[p])
            if self.unit[p] @ (x[i] - x[j]) < self.bound[p] - _TOLERANCE:
                return False
        return True

    def _qp(self, items, soft: bool):
        # One QP for the groups given (block-diagonal), or None if the solver fails. Variables:
        # 2 per robot, then (soft) one slack per pair. Speed and pair rows are tightened by
        # _TIGHTEN (walls' rows and the slacks' s ≥ 0 are not). Built dense, then compressed by
        # hand: scipy's COO and diags constructors cost more than OSQP's whole solve here.
        speed_rows = 4 if self.f.unicycle else self.f.polygon_sides   # then the walls' rows
        n_u = 2 * sum(len(members) for members, _ in items)
        n_p = sum(len(links) for _, links in items)
        n_s = n_p if soft else 0
        n_rows = sum(int(self.nrows[members].sum()) for members, _ in items) + n_p + n_s
        D = np.zeros((n_rows, n_u + n_s))
        h = np.zeros(n_rows)
        tighten = np.zeros(n_rows)
        q = np.zeros(n_u + n_s)
        offsets = []
        base, slack, row = 0, n_u, 0
        for members, links in items:
            offsets.append(base)
            where = {int(a): base + 2 * k for k, a in enumerate(members)}
            for a in members:
                col, nr = where[int(a)], int(self.nrows[a])
                q[col:col + 2] = -self.target[a]
                D[row:row + nr, col:col + 2] = self.G[a, :nr]
                h[row:row + nr] = self.g[a, :nr]
                tighten[row:row + min(nr, speed_rows)] = _TIGHTEN
                row += nr
            for p in links:
                ca, cb = (where[self.local[int(r)]] for r in self.pairs[p])
                D[row, ca:ca + 2] = -self.unit[p]
                D[row, cb:cb + 2] = self.unit[p]
                h[row] = -self.bound[p]
                tighten[row] = _TIGHTEN
                if soft:
                    D[row, slack] = -1.0
                    D[row + 1, slack] = -1.0             # s ≥ 0
                    slack += 1
                    row += 1
                row += 1
            base += 2 * len(members)
        nonzero = D.T != 0
        G = sp.csc_matrix((D.T[nonzero], np.nonzero(nonzero)[1],
                           np.concatenate(([0], np.cumsum(nonzero.sum(axis=1))))),
                          shape=D.shape)
        n_x = n_u + n_s
        weights = np.concatenate((np.ones(n_u), np.full(n_s, _SLACK_WEIGHT)))
        P = sp.csc_matrix((weights, np.arange(n_x), np.arange(n_x + 1)), shape=(n_x, n_x))
        with warnings.catch_warnings():
            # A failed solve is reported through `solved`, not as a warning per step.
            warnings.simplefilter("ignore")
            try:
                sol = qpsolvers.solve_problem(qpsolvers.Problem(P, q, G, h - tighten),
                                              solver=self.f.solver, **self.f._settings)
            except Exception:   # noqa: BLE001 - any solver error is a failed step, reported
                return None
        # The caller checks an answer against the true rows; the fallback takes an inaccurate
        # one too (a best effort, reported as such).
        if sol.x is None or not np.isfinite(sol.x).all() or not (sol.found or soft):
            return None
        return [sol.x[o:o + 2 * len(members)].reshape(-1, 2)
                for o, (members, _) in zip(offsets, items)]

    def _limit(self, members, x) -> np.ndarray:
        f = self.f
        x = np.array(x, dtype=np.float64)
        for k, a in enumerate(members):
            i = self.robots[a]
            x[k] = _limit(f.unicycle, f.speeds[i], f.lookahead * f.max_turn_rate,
                          self.headings[i], x[k, 0], x[k, 1])
        return x

    def _hold(self, members) -> np.ndarray:
        # Stay put: cancel the drift where the speed allows (a unicycle just stops).
        x = np.zeros((len(members), 2))
        if not self.f.unicycle:
            x[:] = -self.drift / self.f.period
            x = self._limit(members, x)
        return x

    def _write(self, members, x, out) -> None:
        for k, a in enumerate(members):
            out[self.robots[a]] = x[k]


def _points(value, name: str, n: int | None, check: bool = True) -> np.ndarray:
    try:
        a = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an (N, 2) array of numbers, got {value!r}") from None
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = "(N, 2)" if n is None else f"({n}, 2)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if check and not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _drift(value) -> np.ndarray:
    d = np.asarray(value, dtype=np.float64) if not isinstance(value, np.ndarray) else value
    if d.shape != (2,) or d.dtype != np.float64 or not (math.isfinite(d[0])
                                                        and math.isfinite(d[1])):
        return _vector(value, "drift", (2,))     # converts, or names what is wrong
    return d


def _vector(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of numbers of shape {shape}, "
                        f"got {value!r}") from None
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _radii(value, n: int) -> np.ndarray:
    try:
        r = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"radii must be a number or an (N,) array (m), got {value!r}") from None
    if r.ndim == 0:
        r = np.full(n, float(r))
    elif r.shape != (n,):
        raise ValueError(f"radii must be one number or have shape ({n},), got {r.shape}")
    if not (np.isfinite(r).all() and (r >= 0).all()):
        raise ValueError(f"radii must be finite and >= 0 (m), got {r.tolist()}")
    return np.ascontiguousarray(r)

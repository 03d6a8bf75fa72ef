"""Collision counting and the barrier filter: the one-step guarantee, runs that never collide,
the closed form against a QP, reported failures, clear errors."""

import math

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tocc_env import safety
from tocc_env.dynamics import move
from tocc_env.safety import BarrierFilter, separation

DT = 0.01


def clearances(points, radii):
    """(N, N) ‖p_i − p_j‖ − (r_i + r_j), +inf on the diagonal: the reference, by numpy."""
    r = np.broadcast_to(np.asarray(radii, float), (len(points),))
    gap = np.linalg.norm(points[:, None] - points[None], axis=-1) - (r[:, None] + r[None])
    np.fill_diagonal(gap, np.inf)
    return gap


def spread(rng, n, side, radius, clear=0.0):
    """n points in [radius, side − radius]², pairwise at least 2·radius + clear apart."""
    pts = []
    while len(pts) < n:
        p = rng.uniform(radius, side - radius, 2)
        if all(np.hypot(*(p - q)) >= 2 * radius + clear for q in pts):
            pts.append(p)
    return np.array(pts)


def unicycle_step(pos, th, v, w, dt, drift, side):
    """Exact arcs: θ' = θ + ωΔ, x' = x + (v/ω)(sin θ' − sin θ), y' = y − (v/ω)(cos θ' − cos θ)."""
    th2 = th + w * dt
    straight = np.abs(w) < 1e-12
    ws = np.where(straight, 1.0, w)
    dx = np.where(straight, v * dt * np.cos(th), (v / ws) * (np.sin(th2) - np.sin(th)))
    dy = np.where(straight, v * dt * np.sin(th), -(v / ws) * (np.cos(th2) - np.cos(th)))
    out = pos + np.stack((dx, dy), axis=1) + drift
    return (out if side is None else np.clip(out, 0.0, side)), th2


def to_unicycle(u, th, ell, speeds, turn):
    """The lookahead mapping, clipped to the actions' box."""
    c, s = np.cos(th), np.sin(th)
    v = np.clip(c * u[:, 0] + s * u[:, 1], -speeds, speeds)
    w = np.clip((-s * u[:, 0] + c * u[:, 1]) / ell, -turn, turn)
    return v, w


def lookahead(pos, th, ell):
    return pos + ell * np.stack((np.cos(th), np.sin(th)), axis=1)


# --- separation -------------------------------------------------------------------------------

def test_separation_counts_pairs_and_caps_the_clearance():
    pos = np.array([[0.0, 0.0], [1.5, 0.0], [10.0, 0.0], [10.0, 1.0]])
    assert separation(pos, 1.0) == (2, -1.0)
    count, gap = separation(pos, [0.1, 0.1, 0.1, 0.1])
    assert count == 0 and gap == pytest.approx(0.8)
    assert separation(pos[:1], 1.0, cap=141.0) == (0, 141.0)
    assert separation(pos[:1], 1.0) == (0, math.inf)
    assert separation(np.array([[0.0, 0.0], [50.0, 0.0]]), 1.0, cap=10.0) == (0, 10.0)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 300), st.floats(0.0, 3.0), st.integers(0, 2**32 - 1))
def test_separation_equals_all_pairs(n, radius, seed):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 100, (n, 2))
    pos[: n // 3] = rng.uniform(40, 45, (n // 3, 2))            # a crowd as well as a spread
    radii = rng.uniform(0, radius, n)
    gap = clearances(pos, radii)
    want_count = int((gap < 0).sum() // 2)
    want_gap = min(float(gap.min()), 200.0) if n > 1 else 200.0
    count, got = separation(pos, radii, cap=200.0)
    assert count == want_count
    assert got == pytest.approx(want_gap, abs=1e-12)


# --- one step: the barrier condition ----------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.integers(2, 12), st.sampled_from([0.25, 0.5, 1.0]), st.booleans(),
       st.integers(0, 2**32 - 1))
def test_one_step_keeps_the_barrier_single_integrators(n, gamma, walls, seed):
    rng = np.random.default_rng(seed)
    side = 10.0
    radius = 0.5
    speeds = rng.uniform(5.0, 12.0, n)
    pos = spread(rng, n, side, radius, clear=rng.choice([0.0, 0.002, 0.05]))
    if rng.random() < 0.5:                                       # robots against the walls
        pos[0, 0] = radius
        pos[-1, 1] = side - radius
    assume((clearances(pos, radius) >= 0).all())
    heading = rng.uniform(0, 2 * np.pi, n)
    u = (speeds * rng.uniform(0, 1, n))[:, None] * np.stack((np.cos(heading), np.sin(heading)), 1)
    drift = rng.uniform(-0.012, 0.012, 2)
    f = BarrierFilter(speeds, radius, DT, gamma=gamma, side=side if walls else None)
    res = f.filter(pos, u, drift=drift)
    assert res.solved
    after = move(pos, res.u, DT, drift, side) if walls else pos + res.u * DT + drift
    h0, h1 = clearances(pos, radius), clearances(after, radius)
    off = ~np.eye(n, dtype=bool)
    assert (h1[off] >= (1 - gamma) * h0[off] - 1e-9).all()
    assert (np.linalg.norm(res.u, axis=1) <= speeds * (1 + 1e-9)).all()
    # A robot farther from everyone than the pair could close in a step, over γ, keeps its
    # command bit for bit.
    reach = DT * (speeds[:, None] + speeds[None]) + 2 * np.hypot(*drift)
    far = (gamma * h0 > 1.01 * reach + 1e-9).all(axis=1)
    assert np.array_equal(res.u[far], u[far])
    assert res.changed == (not np.array_equal(res.u, u))


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 8), st.sampled_from([0.5, 1.0]), st.booleans(), st.integers(0, 2**32 - 1))
def test_one_step_keeps_the_barrier_unicycles(n, gamma, walls, seed):
    rng = np.random.default_rng(seed)
    side, radius, ell, turn = 12.0, 0.5, 0.5, 4.0
    speeds = rng.uniform(5.0, 12.0, n)
    # The filter keeps the lookahead points r_i + r_j + 2ℓ apart: start them so.
    th = rng.uniform(-np.pi, np.pi, n)
    pos = spread(rng, n, side - 2 * ell, radius + ell, clear=rng.choice([0.0, 0.05])) + ell
    pos = pos - ell * np.stack((np.cos(th), np.sin(th)), 1)
    v = rng.uniform(-1, 1, n) * speeds
    w = rng.uniform(-1, 1, n) * turn
    u = (v[:, None] * np.stack((np.cos(th), np.sin(th)), 1)
         + (ell * w)[:, None] * np.stack((-np.sin(th), np.cos(th)), 1))
    drift = rng.uniform(-0.012, 0.012, 2)
    f = BarrierFilter(speeds, radius, DT, gamma=gamma, side=side if walls else None,
                      lookahead=ell, max_turn_rate=turn)
    res = f.filter(pos, u, drift=drift, headings=th)
    assert res.solved
    v1, w1 = to_unicycle(res.u, th, ell, speeds, turn)
    # The filtered commands are inside the actions' box: the mapping back clips nothing.
    np.testing.assert_allclose(v1[:, None] * np.stack((np.cos(th), np.sin(th)), 1)
                               + (ell * w1)[:, None] * np.stack((-np.sin(th), np.cos(th)), 1),
                               res.u, atol=1e-9)
    pos1, th1 = unicycle_step(pos, th, v1, w1, DT, drift, side if walls else None)
    h0 = clearances(lookahead(pos, th, ell), radius + ell)
    h1 = clearances(lookahead(pos1, th1, ell), radius + ell)
    off = ~np.eye(n, dtype=bool)
    assert (h1[off] >= (1 - gamma) * h0[off] - 1e-9).all()
    assert (clearances(pos1, radius)[off] >= 0).all()


def test_identity_when_no_pair_is_active():
    rng = np.random.default_rng(3)
    pos = np.array([[10.0 * i + 5, 10.0 * j + 5] for i in range(8) for j in range(8)])
    u = rng.uniform(-7, 7, (64, 2))
    res = BarrierFilter(np.full(64, 10.0), 1.0, DT, side=100.0).filter(pos, u,
                                                                       drift=[0.01, -0.01])
    assert res.active_pairs == 0 and res.solved and not res.changed
    assert np.array_equal(res.u, u) and res.u is not u


def test_nominal_already_safe_is_kept_even_when_active():
    # Two robots close but flying apart: active (they could close), yet nothing to change.
    f = BarrierFilter([10.0, 10.0], 1.0, DT)
    pos = np.array([[0.0, 0.0], [2.1, 0.0]])
    u = np.array([[-10.0, 0.0], [10.0, 0.0]])
    res = f.filter(pos, u)
    assert res.active_pairs == 1 and not res.changed and np.array_equal(res.u, u)


# --- whole runs -------------------------------------------------------------------------------

def run(f, pos, goals, speeds, steps, drift_fn=None, side=None):
    """Greedy go-to-goal at top speed through the filter; the worst clearance and its counts."""
    worst, collisions, unsolved, active = math.inf, 0, 0, 0
    for k in range(steps):
        to = goals - pos
        dist = np.linalg.norm(to, axis=1, keepdims=True)
        u = np.where(dist > 1e-9, to / np.maximum(dist, 1e-12), 0.0) * np.minimum(
            speeds[:, None], dist / DT)
        drift = np.zeros(2) if drift_fn is None else drift_fn(k * DT)
        res = f.filter(pos, u, drift=drift)
        unsolved += not res.solved
        active = max(active, res.active_pairs)
        pos = move(pos, res.u, DT, drift, side) if side else pos + res.u * DT + drift
        c, g = separation(pos, f.radii)
        collisions += c
        worst = min(worst, g)
    return pos, worst, collisions, unsolved, active


def paper_drift(t):
    return np.array([math.cos(t) - math.cos(t + DT), math.sin(t + DT) - math.sin(t)])


def test_head_on_pair_never_collides():
    speeds = np.array([12.0, 8.0])
    f = BarrierFilter(speeds, 1.0, DT, side=100.0)
    pos = np.array([[30.0, 50.0], [70.0, 50.0]])
    _, worst, collisions, unsolved, active = run(f, pos, pos[::-1].copy(), speeds, 600,
                                                 paper_drift, 100.0)
    assert collisions == 0 and unsolved == 0 and active == 1
    assert 0.0 <= worst < 0.01      # they meet (and, exactly head on, stay: a deadlock)


@pytest.mark.slow
def test_crowd_of_32_swapping_antipodes_never_collides():
    n = 32
    rng = np.random.default_rng(0)
    speeds = rng.uniform(8.0, 12.0, n)
    angles = 2 * np.pi * np.arange(n) / n
    pos = 50.0 + 20.0 * np.stack((np.cos(angles), np.sin(angles)), axis=1)
    f = BarrierFilter(speeds, 1.0, DT, side=100.0)
    _, worst, collisions, unsolved, active = run(f, pos, 100.0 - pos, speeds, 500,
                                                   paper_drift, 100.0)
    assert collisions == 0 and worst >= 0.0
    assert unsolved == 0
    assert active >= 20           # the crowd did meet in the middle


def test_crowd_against_a_corner_never_collides():
    # Goals outside the corner, drift into it: the walls must not push robots into each other.
    n = 12
    rng = np.random.default_rng(1)
    speeds = rng.uniform(8.0, 12.0, n)
    pos = spread(rng, n, 20.0, 1.0, clear=0.1)
    goals = np.tile([-5.0, -5.0], (n, 1))
    f = BarrierFilter(speeds, 1.0, DT, side=100.0)
    _, worst, collisions, unsolved, _ = run(f, pos, goals, speeds, 400,
                                           lambda t: np.array([-0.012, -0.012]), 100.0)
    assert collisions == 0 and worst >= 0.0 and unsolved == 0


@pytest.mark.parametrize("side, drift", [(None, (0.0, 0.0)), (14.0, (0.008, -0.006))])
def test_eight_unicycles_driven_at_each_other_never_collide(side, drift):
    n, radius, ell, turn = 8, 1.0, 0.5, 4.0
    speeds = np.full(n, 10.0)
    angles = 2 * np.pi * np.arange(n) / n
    center = 7.0
    pos = center + 5.0 * np.stack((np.cos(angles), np.sin(angles)), axis=1)
    th = angles + np.pi + 0.3                      # roughly at the centre, all turning alike
    goals = 2 * center - pos
    f = BarrierFilter(speeds, radius, DT, side=side, lookahead=ell, max_turn_rate=turn)
    worst, unsolved = math.inf, 0
    for _ in range(800):
        pts = lookahead(pos, th, ell)
        to = goals - pts
        dist = np.linalg.norm(to, axis=1, keepdims=True)
        u = to / np.maximum(dist, 1e-9) * np.minimum(speeds[:, None], dist / DT)
        res = f.filter(pos, u, drift=drift, headings=th)
        unsolved += not res.solved
        v, w = to_unicycle(res.u, th, ell, speeds, turn)
        pos, th = unicycle_step(pos, th, v, w, DT, np.asarray(drift), side)
        count, gap = separation(pos, radius)
        assert count == 0, f"axles overlap by {-gap} m"
        worst = min(worst, gap)
    assert worst < 1.0 and unsolved == 0          # they did get close


# --- the solver -------------------------------------------------------------------------------

def reference_qp(pos, u, radii, gamma, margin, tighten=0.0):
    """min Σ‖u_i − ū_i‖² s.t. r̂·(u_i − u_j) ≥ −γ(h − m)/Δ + tighten over all pairs, no other
    limit."""
    n = len(pos)
    rows, h = [], []
    for i in range(n):
        for j in range(i + 1, n):
            r = pos[i] - pos[j]
            unit = r / np.linalg.norm(r)
            gap = np.linalg.norm(r) - radii[i] - radii[j]
            row = np.zeros(2 * n)
            row[2 * i:2 * i + 2], row[2 * j:2 * j + 2] = -unit, unit
            rows.append(row)
            h.append(gamma * (gap - margin) / DT - tighten)
    sol = qpsolvers.solve_qp(sp.eye(2 * n, format="csc"), -u.reshape(-1),
                             sp.csc_matrix(np.array(rows)), np.array(h), solver="osqp",
                             eps_abs=1e-10, eps_rel=1e-10, polishing=True, raise_error=False)
    return sol.reshape(n, 2)


def test_closed_form_single_pair_matches_the_qp():
    f = BarrierFilter([20.0, 20.0], [1.0, 0.7], DT)     # speed limits far from binding
    pos = np.array([[10.0, 10.0], [11.5, 11.2]])
    u = np.array([[8.0, 6.0], [-8.0, -4.0]])
    res = f.filter(pos, u)
    assert res.changed and res.solved and res.active_pairs == 1
    want = reference_qp(pos, u, f.radii, f.gamma, f.margin)
    np.testing.assert_allclose(res.u, want, atol=1e-7)
    # The closed form: each takes half the missing relative speed along ±r̂.
    unit = (pos[0] - pos[1]) / np.linalg.norm(pos[0] - pos[1])
    shift = res.u[0] - u[0]
    assert abs(shift[0] * unit[1] - shift[1] * unit[0]) < 1e-12
    assert np.allclose(shift, u[1] - res.u[1], atol=1e-12)


def test_three_robot_group_matches_the_qp():
    f = BarrierFilter(np.full(3, 30.0), 1.0, DT)
    pos = np.array([[0.0, 0.0], [2.1, 0.0], [1.05, 1.9]])
    to = pos.mean(axis=0) - pos
    u = 15.0 * to / np.linalg.norm(to, axis=1, keepdims=True) + [[0.0, 3.0], [0.0, 0.0], [0, 0]]
    res = f.filter(pos, u)
    assert res.active_pairs == 3 and res.solved and res.changed
    # The solver's rows are tightened by 1e-3 m/s (safety._TIGHTEN) against its tolerance.
    np.testing.assert_allclose(res.u, reference_qp(pos, u, f.radii, f.gamma, f.margin,
                                                   safety._TIGHTEN), atol=1e-6)


def test_speed_limit_binding_goes_to_the_qp_and_holds():
    # The chased robot is at top speed, mostly sideways: the closed form would speed it up, so
    # the QP turns it and slows the chaser more.
    f = BarrierFilter([10.0, 10.0], 1.0, DT)
    pos = np.array([[0.0, 0.0], [2.02, 0.0]])
    u = np.array([[10.0, 0.0], [10.0 * math.cos(1.2), 10.0 * math.sin(1.2)]])
    res = f.filter(pos, u)
    assert res.solved and res.changed
    assert (np.linalg.norm(res.u, axis=1) <= 10.0 * (1 + 1e-12)).all()
    missing = -f.gamma * (0.02 - f.margin) / DT + (u[0, 0] - u[1, 0])
    closed_form = u[1] + [0.5 * missing, 0.0]
    assert np.linalg.norm(closed_form) > 10.5 and np.linalg.norm(res.u[1] - closed_form) > 0.1
    gap0 = 2.02 - 2.0
    gap1 = np.linalg.norm((pos[1] + res.u[1] * DT) - (pos[0] + res.u[0] * DT)) - 2.0
    assert gap1 >= (1 - f.gamma) * gap0 - 1e-12


def test_deterministic_to_the_bit():
    rng = np.random.default_rng(5)
    pos = spread(rng, 10, 8.0, 0.5, clear=0.01)
    u = rng.uniform(-8, 8, (10, 2))
    f = BarrierFilter(np.full(10, 12.0), 0.5, DT, side=8.0)
    a = f.filter(pos, u, drift=[0.01, 0.0])
    b = BarrierFilter(np.full(10, 12.0), 0.5, DT, side=8.0).filter(pos, u, drift=[0.01, 0.0])
    assert a.active_pairs > 2 and np.array_equal(a.u, b.u)


def test_unsolvable_steps_are_reported():
    # Overlapping by 1.5 m, they cannot separate in one step: solved=False, and the fallback
    # still pushes them apart as fast as it can.
    f = BarrierFilter([10.0, 10.0], 1.0, DT)
    pos = np.array([[0.0, 0.0], [0.5, 0.0]])
    res = f.filter(pos, np.zeros((2, 2)))
    assert not res.solved and res.changed and res.active_pairs == 1
    after = pos + res.u * DT
    assert np.linalg.norm(after[1] - after[0]) > 0.5 + 0.19
    # Coincident robots: a fixed direction, the same bits every time.
    pos = np.array([[5.0, 5.0], [5.0, 5.0]])
    one, two = f.filter(pos, np.zeros((2, 2))), f.filter(pos, np.zeros((2, 2)))
    assert not one.solved and np.array_equal(one.u, two.u)
    assert np.linalg.norm(one.u[0] - one.u[1]) > 19.0


def test_overlapping_start_recovers():
    speeds = np.array([10.0, 9.0, 11.0])
    f = BarrierFilter(speeds, 1.0, DT, side=100.0)
    pos = np.array([[50.0, 50.0], [50.8, 50.0], [50.4, 50.6]])
    _, _, _, unsolved, _ = run(f, pos, pos.copy(), speeds, 1)
    assert unsolved == 1
    end, *_ = run(f, pos, pos.copy(), speeds, 50)
    assert separation(end, 1.0)[0] == 0


# --- errors -----------------------------------------------------------------------------------

def test_clear_errors():
    with pytest.raises(ValueError, match="radii must be finite and >= 0"):
        BarrierFilter([1.0, 1.0], [-1.0, 1.0], DT)
    with pytest.raises(ValueError, match=r"radii must be one number or have shape \(2,\)"):
        BarrierFilter([1.0, 1.0], [1.0, 1.0, 1.0], DT)
    with pytest.raises(ValueError, match="speeds .* must be finite and > 0"):
        BarrierFilter([1.0, 0.0], 1.0, DT)
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        BarrierFilter([1.0], 1.0, DT, gamma=1.5)
    with pytest.raises(ValueError, match="period must be finite and > 0"):
        BarrierFilter([1.0], 1.0, 0.0)
    with pytest.raises(ValueError, match="both lookahead"):
        BarrierFilter([1.0], 1.0, DT, lookahead=0.5)
    with pytest.raises(ValueError, match="solver 'nope' is not installed"):
        BarrierFilter([1.0], 1.0, DT, solver="nope")
    f = BarrierFilter([1.0, 1.0], 1.0, DT, side=10.0)
    with pytest.raises(ValueError, match=r"u_nominal must have shape \(2, 2\)"):
        f.filter(np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"positions must have shape \(2, 2\)"):
        f.filter(np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="positions contains NaN"):
        f.filter(np.full((2, 2), np.nan), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"drift must have shape \(2,\)"):
        f.filter(np.zeros((2, 2)), np.zeros((2, 2)), drift=[0.0])
    with pytest.raises(ValueError, match=r"robots \[1\] are outside Q"):
        f.filter(np.array([[1.0, 1.0], [11.0, 1.0]]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="headings are for unicycles"):
        f.filter(np.zeros((2, 2)), np.zeros((2, 2)), headings=np.zeros(2))
    uni = BarrierFilter([1.0, 1.0], 1.0, DT, lookahead=0.5, max_turn_rate=4.0)
    with pytest.raises(ValueError, match="needs headings"):
        uni.filter(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"positions must have shape \(N, 2\)"):
        separation(np.zeros(3), 1.0)

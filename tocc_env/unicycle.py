"""Unicycle robots: state (x, y, θ), commanded by a linear speed and a turn rate.

An action is a pair of fractions ``(a0, a1)``: linear speed v = a0·v_i (negative drives in
reverse) and turn rate ω = a1·ω_max, ω_max the scenario's ``max_turn_rate`` (rad/s). Held
constant over a control period Δ, (v, ω) drive the axle along a circular arc, which is integrated
exactly: θ' = θ + ωΔ and, with h = ωΔ/2,

    p' = p + vΔ · sinc(h) · (cos(θ + h), sin(θ + h)),          sinc(h) = sin(h)/h,

the product-to-sum form of x' = x + (v/ω)(sin θ' − sin θ), y' = y − (v/ω)(cos θ' − cos θ). That
form divides by ω and loses digits to cancellation as ω → 0; this one has neither, and its only
series is sinc near 0. The disturbance ∫d is then added and the axle projected onto Q, as in
:mod:`tocc_env.dynamics`.

The analytic controllers ask for a planar velocity u. A unicycle cannot move sideways, but the
point p̃ = p + ℓ(cos θ, sin θ) a distance ℓ ahead of the axle (the near-identity diffeomorphism of
the Robotarium's single-integrator-to-unicycle mapping) can: ṗ̃ = J(θ)(v, ω) with
J = [[cos θ, −ℓ sin θ], [sin θ, ℓ cos θ]], invertible for ℓ > 0. :func:`unicycle_actions`
inverts J so p̃ moves as a single integrator and one controller serves both kinds of robot;
:func:`lookahead_velocity` is J itself.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tocc_env._validation import positive_finite

# Defaults for the paper's world (100 m square on a 1 m grid, v_i = 8–12 m/s, |d| = 1 m/s with
# ρ = 1.2, objects at 0.5–1.5 m/s, dt = 0.01 s; RL uses frame_skip 10, a 0.1 s hold):
# - ℓ sets the placement error: the controllers park p̃ on the centroid, so the axle stops ℓ off
#   it. Measured on the paper's scenario (Lloyd optima at t = 30 s, axles moved ℓ in random
#   directions): H_t grows 0.08–0.10 % at ℓ = 0.5 m, 0.3–0.4 % at 1 m, 1.8–2.4 % at 2.5 m,
#   against the 0.3 % greedy leaves to its local optimum. Hence half a grid cell.
# - p̃'s sideways speed is ℓ·ω, so ω saturates once the sideways demand exceeds ℓ·ω_max. Holding
#   p̃ on a centroid means cancelling d (up to ρ = 1.2 m/s, turning with the disturbance) and
#   following the density (≤ 1.5 m/s): ≈ 2.7 m/s, under ℓ·ω_max = π m/s, so steady tracking does
#   not saturate; only re-orientations toward a target well off the robot's axis do, and those
#   still descend (see unicycle_actions).
# - ω_max is capped by the hold, not by tracking: over a held period Δ, p̃ moves along u rotated by
#   ωΔ/2. Meeting a full sideways demand of 12 m/s at ℓ = 0.5 m would take ω_max = 24 rad/s, i.e.
#   1.2 rad of rotation at Δ = 0.1 s; in a trial (64 robots, p̃ → a target moving at 1 m/s under
#   d) that was 12 % slower to arrive at ℓ = 0.5 m and diverged at ℓ = 0.25 m, while 2π rad/s
#   arrived within 2 % of the best ω_max tried (2–24 rad/s) at both Δ = 0.01 s and 0.1 s: its
#   rotation is ≤ 0.31 rad at Δ = 0.1 s.
DEFAULT_LOOKAHEAD = 0.5          # m
DEFAULT_MAX_TURN_RATE = 2 * math.pi   # rad/s: one turn a second, ℓ·ω_max ≈ 3.1 m/s

_TWO_PI = 2.0 * math.pi
# sinc(h) by its series below this |h|: the first dropped term, h⁸/9!, is < 3e-22 there, far
# under round-off, and sin(h)/h above it is as accurate as sin itself (no cancellation).
_SERIES_BELOW = 1e-2


@njit(cache=True)
def _sinc(h):
    if abs(h) < _SERIES_BELOW:
        h2 = h * h
        return 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0))
    return math.sin(h) / h


@njit(cache=True)
def _wrap(a):
    # (−π, π]. The fast path keeps an in-range heading bit-for-bit; the guards catch the rounding
    # of 2π·k for large k.
    if -math.pi < a <= math.pi:
        return a
    w = a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)
    if w <= -math.pi:
        w += _TWO_PI
    elif w > math.pi:
        w -= _TWO_PI
    return w


@njit(cache=True)
def _advance_unicycle(actions, speeds, max_turn_rate, saturate, positions, headings, duration,
                      drift, side, velocity_out, pos_out, head_out):
    # Arrays of any leading shape (…, N, 2) / (…, N), seen as rows; drift is (2,) for one team or
    # (B, 1, 2) for B teams, and row r moves with drift[r // team]. No checks: the simulator's
    # arrays are its own float64, C-contiguous ones.
    actions = actions.reshape(-1, 2)
    speeds = speeds.reshape(-1)
    positions = positions.reshape(-1, 2)
    headings = headings.reshape(-1)
    drift = drift.reshape(-1, 2)
    velocity_out = velocity_out.reshape(-1, 2)
    pos_out = pos_out.reshape(-1, 2)
    head_out = head_out.reshape(-1)
    rows = positions.shape[0]
    team = max(rows // drift.shape[0], 1)
    for r in range(rows):
        a0 = actions[r, 0]
        a1 = actions[r, 1]
        if saturate:
            a0 = min(max(a0, -1.0), 1.0)
            a1 = min(max(a1, -1.0), 1.0)
        v = a0 * speeds[r]
        th = headings[r]
        h = 0.5 * (a1 * max_turn_rate) * duration
        velocity_out[r, 0] = v * math.cos(th)
        velocity_out[r, 1] = v * math.sin(th)
        chord = v * duration * _sinc(h)
        mid = th + h
        d = r // team
        x = positions[r, 0] + chord * math.cos(mid) + drift[d, 0]
        y = positions[r, 1] + chord * math.sin(mid) + drift[d, 1]
        pos_out[r, 0] = min(max(x, 0.0), side)
        pos_out[r, 1] = min(max(y, 0.0), side)
        head_out[r] = _wrap(th + 2.0 * h)


@njit(cache=True)
def _to_actions(u, headings, speeds, max_turn_rate, lookahead, out):
    u = u.reshape(-1, 2)
    headings = headings.reshape(-1)
    speeds = speeds.reshape(-1)
    out = out.reshape(-1, 2)
    for r in range(u.shape[0]):
        c = math.cos(headings[r])
        s = math.sin(headings[r])
        v = c * u[r, 0] + s * u[r, 1]
        w = (c * u[r, 1] - s * u[r, 0]) / lookahead
        out[r, 0] = min(max(v / speeds[r], -1.0), 1.0)
        out[r, 1] = min(max(w / max_turn_rate, -1.0), 1.0)


@njit(cache=True)
def _to_velocity(actions, headings, speeds, max_turn_rate, lookahead, out):
    actions = actions.reshape(-1, 2)
    headings = headings.reshape(-1)
    speeds = speeds.reshape(-1)
    out = out.reshape(-1, 2)
    for r in range(actions.shape[0]):
        c = math.cos(headings[r])
        s = math.sin(headings[r])
        v = actions[r, 0] * speeds[r]
        side_speed = lookahead * (actions[r, 1] * max_turn_rate)
        out[r, 0] = c * v - s * side_speed
        out[r, 1] = s * v + c * side_speed


@njit(cache=True)
def _all_above(values, low):
    # One compiled pass: numpy's isfinite().all() cost more than the motion itself for a team of
    # four. NaN fails the comparison, and inf the second one.
    for v in values:
        if not (v > low and abs(v) < np.inf):
            return False
    return True


def _array(value: np.ndarray, name: str, shape: tuple[int, ...] | None = None,
           pairs: bool = True) -> np.ndarray:
    try:
        a = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of numbers, got {value!r}") from None
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if pairs and (a.ndim < 2 or a.shape[-1] != 2):
        raise ValueError(f"{name} must have shape (..., N, 2), got {a.shape}")
    if not _all_above(a.reshape(-1), -np.inf):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _speeds(speeds: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    spd = _array(speeds, "speeds", shape, pairs=False)
    if not _all_above(spd.reshape(-1), 0.0):
        raise ValueError(f"speeds (top speeds v_i, m/s) must be > 0, got {spd.tolist()}")
    return spd


def advance_unicycle(actions: np.ndarray, speeds: np.ndarray, max_turn_rate: float,
                     saturate: bool, positions: np.ndarray, headings: np.ndarray,
                     duration: float, drift: np.ndarray, side: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One zero-order-hold period: ``(velocity, positions after it, headings after it)``.

    ``actions`` (…, N, 2) are ``(a0, a1)`` fractions: v = a0·v_i, ω = a1·``max_turn_rate``; with
    ``saturate`` each is first clipped to [−1, 1]. The axle moves along the exact arc of the
    constant (v, ω) over ``duration``, plus ``drift`` (∫d over the period, (2,) for one team or
    (B, 1, 2) for B teams, as in :func:`tocc_env.dynamics.move`), and is then projected onto
    Q = [0, side]² coordinate by coordinate; a robot pushed against a wall slides along it and
    still turns. Headings come back in (−π, π]. ``velocity`` is the axle's planar velocity at the
    start of the period, v·(cos θ, sin θ). ``positions`` (…, N, 2), ``speeds`` and ``headings``
    (…, N).
    """
    pos = _array(positions, "positions")
    act = _array(actions, "actions", pos.shape)
    spd = _speeds(speeds, pos.shape[:-1])
    head = _array(headings, "headings", pos.shape[:-1], pairs=False)
    turn = positive_finite(max_turn_rate, "max_turn_rate")
    length = positive_finite(side, "side")
    try:
        dur = float(duration)
    except (TypeError, ValueError):
        raise TypeError(f"duration must be a real number, got {duration!r}") from None
    if not (0.0 <= dur < math.inf):
        raise ValueError(f"duration must be finite and >= 0, got {dur}")
    d = _array(drift, "drift", pairs=False)
    if d.shape != (2,) and d.shape != pos.shape[:-2] + (1, 2):
        raise ValueError(f"drift must have shape (2,) or {pos.shape[:-2] + (1, 2)} (one (x, y) "
                         f"per team), got {d.shape}")
    velocity, out, head_out = np.empty(pos.shape), np.empty(pos.shape), np.empty(head.shape)
    _advance_unicycle(act, spd, turn, bool(saturate), pos, head, dur, d, length, velocity, out,
                      head_out)
    return velocity, out, head_out


def unicycle_actions(u: np.ndarray, headings: np.ndarray, speeds: np.ndarray,
                     max_turn_rate: float, lookahead: float = DEFAULT_LOOKAHEAD) -> np.ndarray:
    """Actions (…, N, 2) that move each lookahead point p̃ with the planar velocity ``u`` (m/s).

    v = cos θ·u_x + sin θ·u_y and ω = (−sin θ·u_x + cos θ·u_y)/ℓ, returned as fractions
    (v/v_i, ω/``max_turn_rate``), each clipped to [−1, 1]. Unclipped, p̃ moves at exactly u at the
    instant of the command. Clipping is per component: a sideways demand above ℓ·ω_max saturates
    ω, and a robot asked to go abeam then turns nearly in place at ω_max (v is only u's small
    forward part) until it faces the way; a demand behind it is met in reverse, without turning.
    A forward demand above v_i saturates v. Either way the velocity p̃ gets keeps the sign of each
    of u's components in the robot's frame, so its inner product with u stays positive: any
    controller that decreases ‖p̃ − target‖ under u still does, only slower. Over a held period Δ, p̃ moves by
    Δ·sinc(ωΔ/2)·R(ωΔ/2)·ṗ̃: the instantaneous velocity turned by half the heading change.
    """
    vel = _array(u, "u")
    head = _array(headings, "headings", vel.shape[:-1], pairs=False)
    spd = _speeds(speeds, vel.shape[:-1])
    out = np.empty(vel.shape)
    _to_actions(vel, head, spd, positive_finite(max_turn_rate, "max_turn_rate"),
                positive_finite(lookahead, "lookahead"), out)
    return out


def lookahead_velocity(actions: np.ndarray, headings: np.ndarray, speeds: np.ndarray,
                       max_turn_rate: float, lookahead: float = DEFAULT_LOOKAHEAD) -> np.ndarray:
    """Planar velocity (…, N, 2) of each lookahead point under ``actions``: J(θ)·(v, ω).

    v(cos θ, sin θ) + ℓω(−sin θ, cos θ) with v = a0·v_i, ω = a1·``max_turn_rate``; linear in the
    actions and not clipped (a safety filter can build constraints on them from it).
    """
    act = _array(actions, "actions")
    head = _array(headings, "headings", act.shape[:-1], pairs=False)
    spd = _speeds(speeds, act.shape[:-1])
    out = np.empty(act.shape)
    _to_velocity(act, head, spd, positive_finite(max_turn_rate, "max_turn_rate"),
                 positive_finite(lookahead, "lookahead"), out)
    return out


def lookahead_points(positions: np.ndarray, headings: np.ndarray,
                     lookahead: float = DEFAULT_LOOKAHEAD) -> np.ndarray:
    """p̃ = p + ℓ(cos θ, sin θ), (…, N, 2). Not projected onto Q: near a wall p̃ may lie up to ℓ
    outside it."""
    pos = _array(positions, "positions")
    head = _array(headings, "headings", pos.shape[:-1], pairs=False)
    ell = positive_finite(lookahead, "lookahead")
    return pos + ell * np.stack((np.cos(head), np.sin(head)), axis=-1)

"""Robot motion ṗ = u + d(t), integrated exactly over a zero-order-hold control period.

With u held constant over [t, t+Δ], p(t+Δ) = p + uΔ + ∫ d, and the scenario gives ∫ d in closed
form, so no sub-steps are needed. Robots are kept inside Q by projection onto the square.

The loops are compiled: for one team of a few robots, numpy's per-call overhead, not the
arithmetic, was most of an env step's motion cost. They do the arithmetic of the numpy
expressions in the docstrings, operation by operation, so results are the same to the bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from tocc_env.scenario import Scenario


@njit(cache=True)
def _advance(actions, speeds, command, saturate, positions, duration, drift, team, side, velocity,
             out):
    # Arrays of any leading shape (…, N, 2), seen as rows: the robots of all teams, flattened;
    # row r moves with its team's drift[r // team]. Reshaped here, where a view costs nothing.
    actions = actions.reshape(-1, 2)
    speeds = speeds.reshape(-1)
    positions = positions.reshape(-1, 2)
    drift = drift.reshape(-1, 2)
    velocity = velocity.reshape(-1, 2)
    out = out.reshape(-1, 2)
    for r in range(positions.shape[0]):
        if command:
            ax = actions[r, 0]
            ay = actions[r, 1]
            if saturate:
                norm = np.sqrt(ax * ax + ay * ay)
                if norm > 1.0:
                    ax = ax / norm
                    ay = ay / norm
            velocity[r, 0] = ax * speeds[r]
            velocity[r, 1] = ay * speeds[r]
        d = r // team
        for c in range(2):
            out[r, c] = min(max(positions[r, c] + velocity[r, c] * duration + drift[d, c], 0.0),
                            side)


_NO_SPEEDS = np.empty(0)   # move() commands nothing


def _float_array(value: np.ndarray, shape: tuple[int, ...] | None, name: str) -> np.ndarray:
    a = np.ascontiguousarray(value, dtype=np.float64)
    if a.shape[-1:] != (2,) or (shape is not None and a.shape != shape):
        want = shape if shape is not None else "(..., N, 2)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    return a


def advance(actions: np.ndarray, speeds: np.ndarray, saturate: bool, positions: np.ndarray,
            duration: float, drift: np.ndarray, side: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """One zero-order-hold period: ``(velocity, positions after it)``.

    ``velocity`` u_i = a_i·v_i, with ‖a_i‖ clipped to 1 when ``saturate`` (‖u_i‖ ≤ v_i); the
    positions are ``move(positions, velocity, duration, drift, side)``. ``actions`` and
    ``positions`` are (…, N, 2), ``speeds`` (…, N): one team, or B teams with a leading B axis.
    """
    pos = _float_array(positions, None, "positions")
    act = _float_array(actions, pos.shape, "actions")
    spd = np.ascontiguousarray(speeds, dtype=np.float64)
    if spd.shape != pos.shape[:-1]:
        raise ValueError(f"speeds must have shape {pos.shape[:-1]}, got {spd.shape}")
    velocity = np.empty(pos.shape)
    out = np.empty(pos.shape)
    _run(act, spd, True, saturate, pos, duration, drift, side, velocity, out)
    return velocity, out


def integrate(positions: np.ndarray, velocity: np.ndarray, scenario: Scenario, t: float,
              duration: float) -> np.ndarray:
    """Positions after ``duration`` seconds of the constant command ``velocity`` from time ``t``."""
    return move(positions, velocity, duration, scenario.disturbance_displacement(t, duration),
                scenario.side)


def move(positions: np.ndarray, velocity: np.ndarray, duration: float, drift: np.ndarray,
         side: float) -> np.ndarray:
    """``clip(p + u·duration + drift, 0, side)``: the move, projected onto Q = [0, side]².

    ``positions`` and ``velocity`` (…, N, 2); ``drift`` is ∫d over the period
    (:meth:`Scenario.disturbance_displacement`): (2,) for one team (N, 2), (B, 1, 2) for B teams
    (B, N, 2).
    """
    pos = _float_array(positions, None, "positions")
    vel = _float_array(velocity, pos.shape, "velocity")
    out = np.empty(pos.shape)
    _run(vel, _NO_SPEEDS, False, False, pos, duration, drift, side, vel, out)
    return out


def _run(actions, speeds, command, saturate, pos, duration, drift, side, velocity, out) -> None:
    d = np.ascontiguousarray(drift, dtype=np.float64)
    team = pos.shape[-2] if pos.ndim > 1 else 1
    if d.size * team < pos.size:
        raise ValueError(f"drift must have one (x, y) per team: got {d.size // 2} for "
                         f"{pos.size // (2 * team)} teams")
    _advance(actions, speeds, command, bool(saturate), pos, float(duration), d, team, float(side),
             velocity, out)

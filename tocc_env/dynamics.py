"""Robot motion ṗ = u + d(t), integrated exactly over a zero-order-hold control period.

With u held constant over [t, t+Δ], p(t+Δ) = p + uΔ + ∫ d, and the scenario gives ∫ d in closed
form, so no sub-steps are needed. Robots are kept inside Q by projection onto the square.
"""

from __future__ import annotations

import numpy as np

from tocc_env.scenario import Scenario


def commanded_velocity(actions: np.ndarray, speeds: np.ndarray, saturate: bool) -> np.ndarray:
    """u_i = a_i·v_i, with ‖a_i‖ clipped to 1 when the scenario saturates (‖u_i‖ ≤ v_i).

    ``actions`` (…, N, 2) and ``speeds`` (…, N): one team, or B teams with a leading B axis.
    """
    a = np.asarray(actions, dtype=float)
    if saturate:
        norms = np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1])
        over = norms > 1.0
        if over.any():
            a = a.copy()
            a[over] /= norms[over, None]
    return a * speeds[..., None]


def integrate(positions: np.ndarray, velocity: np.ndarray, scenario: Scenario, t: float,
              duration: float, out: np.ndarray | None = None) -> np.ndarray:
    """Positions after ``duration`` seconds of the constant command ``velocity`` from time ``t``."""
    return move(positions, velocity, duration, scenario.disturbance_displacement(t, duration),
                scenario.side, out)


def move(positions: np.ndarray, velocity: np.ndarray, duration: float, drift: np.ndarray,
         side: float, out: np.ndarray | None = None) -> np.ndarray:
    """``p + u·duration + drift``, projected onto Q = [0, side]².

    ``drift`` is ∫d over the period (:meth:`Scenario.disturbance_displacement`), broadcast
    against ``positions``: (2,) for one team (N, 2), (B, 1, 2) for B teams (B, N, 2).
    """
    new = positions + velocity * duration + drift
    return np.clip(new, 0.0, side, out=out)

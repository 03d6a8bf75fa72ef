"""Robot motion ṗ = u + d(t), integrated exactly over a zero-order-hold control period.

With u held constant over [t, t+Δ], p(t+Δ) = p + uΔ + ∫ d, and the scenario gives ∫ d in closed
form, so no sub-steps are needed. Robots are kept inside Q by projection onto the square.
"""

from __future__ import annotations

import numpy as np

from tocc_env.scenario import Scenario


def commanded_velocity(actions: np.ndarray, speeds: np.ndarray, saturate: bool) -> np.ndarray:
    """u_i = a_i·v_i, with ‖a_i‖ clipped to 1 when the scenario saturates (‖u_i‖ ≤ v_i)."""
    a = np.asarray(actions, dtype=float)
    if saturate:
        norms = np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1])
        over = norms > 1.0
        if over.any():
            a = a.copy()
            a[over] /= norms[over, None]
    return a * speeds[:, None]


def integrate(positions: np.ndarray, velocity: np.ndarray, scenario: Scenario, t: float,
              duration: float, out: np.ndarray | None = None) -> np.ndarray:
    """Positions after ``duration`` seconds of the constant command ``velocity`` from time ``t``."""
    new = positions + velocity * duration + scenario.disturbance_displacement(t, duration)
    return np.clip(new, 0.0, scenario.side, out=out)

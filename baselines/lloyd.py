"""Lloyd's gradient descent on the time-cost metric: every robot moves toward its cell's centroid."""

from __future__ import annotations

import math

import numpy as np

from baselines._local import LocalController
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario


class LloydController(LocalController):
    """Proportional pursuit of the centroid, u_i = −k (p_i − C_i) (Cortés et al., 2004).

    ## Description
    The classical continuous-time Lloyd algorithm the paper compares against (Section 5, k = 0.4).
    By eq. (10), ∂H_t/∂p_i = (2/v_i²) M_i (p_i − C_i), so u_i is a descent direction of H_t for
    every robot; with a static density the team settles in a centroidal configuration, a local
    minimum of H_t. It ignores the disturbance and the motion of the centroids (no feed-forward),
    so on the paper's scenario it lags the moving objects.

    ## Arguments
    - ``scenario``: the scenario the policy runs on.
    - ``k``: the proportional gain, 1/s (0.4, the paper's).
    - ``saturate``: clip ‖u_i‖ ≤ v_i; defaults to the scenario's ``saturate`` (the paper does not
      say, DESIGN.md gap 10: it barely matters). ``False`` needs ``scenario.saturate`` False.
    - ``layout``: the env's observation layout (default ``ObservationLayout()``).

    ## Observations used
    Own position, own top speed and the centroid offset C_i − p_i. Nothing privileged.
    """

    def __init__(self, scenario: Scenario, k: float = 0.4, *, saturate: bool | None = None,
                 layout: ObservationLayout | None = None):
        if not (isinstance(k, (int, float)) and math.isfinite(k) and k > 0):
            raise ValueError(f"k (the Lloyd gain, 1/s) must be a positive number, got {k!r}")
        super().__init__(scenario, name="lloyd",
                         saturate=scenario.saturate if saturate is None else saturate,
                         layout=layout)
        self.k = float(k)

    def control(self, local: dict[str, np.ndarray]) -> np.ndarray:
        return self.k * local["centroid_offset"]

"""The greedy heuristic: run to the centroid at full speed, slow down only when nearly there."""

from __future__ import annotations

import math

import numpy as np

from baselines._local import LocalController
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario


class GreedyCentroidController(LocalController):
    """Full speed toward the own cell's centroid, proportional inside a small radius.

    ## Description
    u_i = v_i (C_i − p_i) / max(‖C_i − p_i‖, r): top speed straight at the centroid, then a
    proportional approach of gain v_i / r inside the radius r, so it does not chatter around the
    target. It is the fastest way down the gradient of eq. (10) that respects ‖u_i‖ ≤ v_i, the
    strongest simple heuristic, and the bar learned agents must clear besides the fixed-time
    controller. Like Lloyd it has no feed-forward of the centroid's motion and no disturbance
    rejection: the steady error inside the radius is about ‖d‖·r / v_i.

    ## Arguments
    - ``scenario``: the scenario the policy runs on.
    - ``radius``: r, m, the distance to the centroid under which it slows down (1 m: the grid
      spacing of the paper's scenario, below which the centroid itself is uncertain). It must
      exceed v_i·Δ/2 (Δ the control period) or the approach overshoots.
    - ``layout``: the env's observation layout (default ``ObservationLayout()``).

    ## Observations used
    Own position, own top speed and the centroid offset C_i − p_i. Nothing privileged.
    """

    def __init__(self, scenario: Scenario, radius: float = 1.0, *,
                 layout: ObservationLayout | None = None):
        if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
            raise ValueError(f"radius (m) must be a positive number, got {radius!r}")
        stable = max(scenario.speeds) * scenario.step_period / 2
        if radius <= stable:
            raise ValueError(f"radius = {radius} m must exceed v_max·Δ/2 = {stable:.3g} m, or the "
                             "proportional approach overshoots the centroid every step")
        super().__init__(scenario, name="greedy", saturate=True, layout=layout)
        self.radius = float(radius)

    def control(self, local: dict[str, np.ndarray]) -> np.ndarray:
        offset = local["centroid_offset"]
        reach = np.maximum(np.hypot(offset[:, 0], offset[:, 1]), self.radius)
        return offset * (local["speed"] / reach)[:, None]

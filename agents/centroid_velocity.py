"""The ``centroid_velocity`` observation entry, measured over a trained policy's own control period.

The env differences each robot's cell centroid over its step; a policy trained with frame skip
acts less often than that when it runs in an env that does not skip frames (the benchmark's), and
a one-step difference of a grid centroid is noisy (DESIGN.md, gap 7). A trained policy therefore
recomputes the entry from the centroids it saw at its own previous call: with the training env's
frame skip the two are the same number.
"""

from __future__ import annotations

import numpy as np

from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario


class CentroidVelocity:
    """Replaces the ``centroid_velocity`` entry of a team's observation block (N, D) by the
    centroid's displacement since the previous call over ``period`` seconds, in units of the
    team's top speed as the env writes it (0 at the first call of an episode)."""

    def __init__(self, layout: ObservationLayout, scenario: Scenario, period: float):
        self._slices = layout.slices
        self._side = scenario.side
        self._scale = period * float(np.max(scenario.speeds_array))
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        s = self._slices
        out = np.array(obs, dtype=np.float64)
        centroid = out[:, s["position"]] + out[:, s["centroid_offset"]]   # C / side
        if self._previous is None or len(self._previous) != len(out):
            out[:, s["centroid_velocity"]] = 0.0
        else:
            out[:, s["centroid_velocity"]] = (centroid - self._previous) * self._side / self._scale
        self._previous = centroid
        return out

"""What the PettingZoo and Gymnasium shells share around a :class:`CoverageSim`: rendering,
closing, and the public view of the state (``scenario``, ``positions``, ``time``, the accident
log)."""

from __future__ import annotations

import numpy as np

from tocc_env.incidents import Accident, summarize
from tocc_env.scenario import Scenario
from tocc_env.simulation import CoverageSim


class SimShell:
    """Mixin for an env that holds ``self.sim``, ``self.render_mode`` and ``self._viewer``."""

    sim: CoverageSim
    render_mode: str | None
    _viewer = None

    def render(self):
        if self.render_mode is None:
            return None
        if self.sim.stats is None:
            raise RuntimeError("render() called before reset()")
        frame = self.sim.frame()
        if self.render_mode == "rgb_array":
            return frame
        if self._viewer is None:
            from tocc_env.rendering import HumanViewer
            self._viewer = HumanViewer(title=f"tocc_env: {self.scenario.name}")
        self._viewer.show(frame)
        return None

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    @property
    def scenario(self) -> Scenario:
        return self.sim.scenario

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) robot positions, m (a copy)."""
        return self.sim.positions.copy()

    @property
    def time(self) -> float:
        """Simulated time of the current state, s."""
        return self.sim.time

    @property
    def accident_log(self) -> list[Accident]:
        """Accidents of the episode so far, in order of occurrence (phase 2; empty when none)."""
        return self.sim.accident_log

    def accident_summary(self) -> dict[str, float | int]:
        """``count``, ``resolved``, and the ``mean``, ``p95`` and ``worst`` response time, s."""
        return summarize(self.accident_log)

"""The one policy protocol shared by analytic controllers and learned agents.

A policy is built from the scenario it will run on (plus its own parameters), is ``reset()`` at
the start of every episode, and maps the ParallelEnv's observation dict to an action dict. It acts
every ``control_period`` seconds (a multiple of the env step; the runner holds its action in
between). A policy that reads anything beyond the observations must say so in its name.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from tocc_env.scenario import Scenario


@runtime_checkable
class Policy(Protocol):
    name: str
    control_period: float

    def reset(self) -> None: ...

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


class RandomPolicy:
    """Uniform random actions in the unit disc (the floor every controller must beat)."""

    def __init__(self, scenario: Scenario, seed: int = 0):
        self.name = "random"
        self.control_period = scenario.step_period
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self._seed)

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = {}
        for agent in observations:
            r, phi = np.sqrt(self._rng.uniform()), self._rng.uniform(0, 2 * np.pi)
            out[agent] = np.array([r * np.cos(phi), r * np.sin(phi)], dtype=np.float32)
        return out


class StillPolicy:
    """Every robot stays where it starts (apart from the disturbance)."""

    def __init__(self, scenario: Scenario):
        self.name = "still"
        self.control_period = scenario.step_period

    def reset(self) -> None:
        pass

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {agent: np.zeros(2, dtype=np.float32) for agent in observations}

"""The shell every trained agent (SB3, BenchMARL, RLlib) shares behind the policy protocol.

:class:`TrainedPolicy` turns the observation dict into the team's block, lets the subclass's
network act on it and returns the action dict. :class:`CentroidVelocity` is the one entry a trained
policy measures itself, the ``centroid_velocity``, over its own control period. The env differences each robot's cell centroid over its step; a policy trained with frame skip
acts less often than that when it runs in an env that does not skip frames (the benchmark's), and
a one-step difference of a grid centroid is noisy (DESIGN.md, gap 7). A trained policy therefore
recomputes the entry from the centroids it saw at its own previous call: with the training env's
frame skip the two are the same number.
"""

from __future__ import annotations

import numpy as np

from agents.checkpoints import ModelLoadError
from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario


def check_control_period(period: float, scenario: Scenario, source: object) -> None:
    """Raise :class:`~agents.checkpoints.ModelLoadError` unless a trained policy's control
    ``period`` (s) is a whole number (≥ 1) of ``scenario``'s env steps: the runner can only hold
    an action for whole steps. ``source`` names the model in the message."""
    ratio = period / scenario.step_period
    if abs(ratio - round(ratio)) > 1e-9 or period < scenario.step_period:
        raise ModelLoadError(f"{source} acts every {period} s, not a whole number of the "
                             f"scenario's env steps ({scenario.step_period} s)")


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


class TrainedPolicy:
    """Base of the trained agents (the :class:`tocc_env.policy.Policy` protocol).

    ``name``, ``control_period`` and ``layout`` (the training env's
    :class:`~tocc_env.observation.ObservationLayout`); ``reset()`` forgets the previous centroids;
    ``policy(observations)`` stacks the team's block (N, D) in the dict's order, replaces its
    ``centroid_velocity`` entry (:class:`CentroidVelocity`), and maps it to actions through the
    subclass's :meth:`_act`, clipped to [−1, 1]² (float32).
    """

    def __init__(self, scenario: Scenario, *, control_period: float, layout: ObservationLayout,
                 name: str):
        self.name = name
        self.control_period = control_period
        self.layout = layout
        self._centroid_velocity = CentroidVelocity(layout, scenario, control_period)

    def reset(self) -> None:
        self._centroid_velocity.reset()

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        actions = self.act(np.stack([np.asarray(observations[a], dtype=np.float64)
                                     for a in agents]))
        return {a: actions[i] for i, a in enumerate(agents)}

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 2) float32 for the team's observation block (N, D)."""
        if obs.ndim != 2 or obs.shape[1] != self.layout.size:
            raise ValueError(
                f"{self.name} reads observations of {self.layout.size} entries (its layout: "
                f"{self.layout.describe()}), got a block of shape {obs.shape}: build the env "
                f"with agents.benchmark_run.observation_options(policy)")
        actions = self._act(self._centroid_velocity(obs))
        return np.clip(actions, -1.0, 1.0).astype(np.float32)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        """The network's actions (N, 2) for the block with its centroid velocity measured."""
        raise NotImplementedError

"""The shared shell of the analytic controllers: observation dict in, action dict out.

Every controller here acts from the robots' local observations only (the same vectors the learned
agents get), decoded to SI units with :meth:`~tocc_env.observation.ObservationLayout.unpack`. A
subclass computes the velocity command u (m/s) of the whole team at once; this base turns it into
the env's actions, the fractions u_i / v_i, saturating ‖u_i‖ ≤ v_i when asked to.
"""

from __future__ import annotations

import numpy as np

from tocc_env.observation import ObservationLayout
from tocc_env.scenario import Scenario, agent_names


class LocalController:
    """Base of the analytic policies (the :class:`tocc_env.policy.Policy` protocol).

    Arguments:
        scenario: the scenario the policy will run on (sizes, speeds, step period).
        name: the policy's label in tables.
        saturate: clip ‖u_i‖ to v_i. ``False`` sends the raw command, which only a scenario with
            ``saturate=False`` (an unbounded action space) accepts; a ``ValueError`` says so here
            rather than at the first step.
        layout: the env's :class:`~tocc_env.observation.ObservationLayout` (the default one,
            4 neighbours and no risk patch, unless given).

    Robots flagged ``dispatched`` (away at an accident, flown by the env) get a zero action.
    """

    def __init__(self, scenario: Scenario, *, name: str, saturate: bool,
                 layout: ObservationLayout | None = None):
        if not isinstance(scenario, Scenario):
            raise TypeError(f"a policy is built from a Scenario, got {type(scenario).__name__}")
        if not saturate and scenario.saturate:
            raise ValueError(f"policy {name!r} sends unsaturated commands (‖u_i‖ may exceed v_i), "
                             "which a scenario with saturate=True rejects as out of its action "
                             "space: run it on scenario.replace(saturate=False)")
        self.scenario = scenario
        self.name = name
        self.saturate = bool(saturate)
        self.layout = ObservationLayout() if layout is None else layout
        self.control_period = scenario.step_period
        self._agents = agent_names(scenario.n_robots)

    def reset(self) -> None:
        """Start of an episode: stateless controllers have nothing to forget."""

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        local = self.decode(observations)
        u = self.control(local)
        u[local["dispatched"] > 0.5] = 0.0
        action = u / local["speed"][:, None]
        if self.saturate:
            norm = np.hypot(action[:, 0], action[:, 1])
            over = norm > 1.0
            action[over] /= norm[over, None]
        return {agent: action[i].astype(np.float32) for i, agent in enumerate(self._agents)}

    def decode(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The team's observations in SI units (see ``ObservationLayout.unpack``), rows by robot."""
        try:
            block = np.stack([observations[a] for a in self._agents])
        except KeyError as missing:
            raise ValueError(f"policy {self.name!r} needs the observation of every robot of the "
                             f"scenario; {missing} is missing (got {sorted(observations)})") from None
        sc = self.scenario
        return self.layout.unpack(block, side=sc.side, speeds=sc.speeds_array, horizon=sc.horizon)

    def control(self, local: dict[str, np.ndarray]) -> np.ndarray:
        """The (N, 2) velocity command u in m/s from the decoded observations."""
        raise NotImplementedError

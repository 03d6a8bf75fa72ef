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
from tocc_env.unicycle import DEFAULT_LOOKAHEAD, unicycle_actions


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

    Robots flagged ``dispatched`` (away at an accident, flown by the env) get a zero action;
    robots that have failed (no observation) get none. On unicycles (the layout has a
    ``heading``) every controller steers the point ``DEFAULT_LOOKAHEAD`` ahead of the axle.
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
        self.layout = (ObservationLayout(heading=scenario.dynamics == "unicycle") if layout is None
                       else layout)
        self.control_period = scenario.step_period
        self._agents = agent_names(scenario.n_robots)

    def reset(self) -> None:
        """Start of an episode: stateless controllers have nothing to forget."""

    def __call__(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        local = self.decode(observations)
        with np.errstate(invalid="ignore", divide="ignore"):   # rows of failed robots are NaN
            u = self.control(local)
        u[local["dispatched"] > 0.5] = 0.0
        if "heading" in local:
            sc = self.scenario
            action = unicycle_actions(np.nan_to_num(u), np.nan_to_num(local["heading"]), sc.speeds_array,
                                      sc.max_turn_rate, DEFAULT_LOOKAHEAD)
        else:
            action = u / local["speed"][:, None]
            if self.saturate:
                norm = np.hypot(action[:, 0], action[:, 1])
                over = norm > 1.0
                action[over] /= norm[over, None]
        return {agent: action[i].astype(np.float32) for i, agent in enumerate(self._agents)
                if agent in observations}

    def decode(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The team's observations in SI units (see ``ObservationLayout.unpack``), rows by robot.

        Robots that have failed (absent from ``observations``, which only a scenario with
        failures allows) get rows of NaN. For unicycles
        the controlled point is the one ``DEFAULT_LOOKAHEAD`` ahead of the axle: ``position``
        and ``centroid_offset`` are that point's, so every controller steers it as a single
        integrator (:func:`~tocc_env.unicycle.unicycle_actions` turns its command into
        unicycle actions)."""
        unknown = sorted(set(observations) - set(self._agents))
        if unknown or not observations:
            raise ValueError(f"policy {self.name!r} got observations for {unknown or 'no robot'}; "
                             f"its robots are {self._agents[0]} … {self._agents[-1]}")
        missing = [a for a in self._agents if a not in observations]
        if missing and not self.scenario.may_fail:
            raise ValueError(f"policy {self.name!r} needs the observation of every robot of the "
                             f"scenario (robots leave only by failing); {missing} missing")
        present = [a for a in self._agents if a in observations]
        rows = np.stack([observations[a] for a in present])
        if rows.ndim != 2 or rows.shape[1] != self.layout.size:
            # Read with another layout the entries after the first ones shift, silently.
            raise ValueError(f"policy {self.name!r} reads observations of {self.layout.size} "
                             f"entries (its layout: {self.layout.describe()}), got "
                             f"{rows.shape[1:]}: build it with layout=env.layout")
        block = np.full((len(self._agents), rows.shape[1]), np.nan)
        block[[self._agents.index(a) for a in present]] = rows
        sc = self.scenario
        local = self.layout.unpack(block, side=sc.side, speeds=sc.speeds_array,
                                   horizon=sc.horizon)
        if "heading" in local:
            ahead = DEFAULT_LOOKAHEAD * np.stack([np.cos(local["heading"]),
                                                  np.sin(local["heading"])], axis=-1)
            local["position"] = local["position"] + ahead
            local["centroid_offset"] = local["centroid_offset"] - ahead
        return local

    def control(self, local: dict[str, np.ndarray]) -> np.ndarray:
        """The (N, 2) velocity command u in m/s from the decoded observations."""
        raise NotImplementedError

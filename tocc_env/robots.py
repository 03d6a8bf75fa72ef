"""``RobotTeam``: what real robots add to a step — their motion kind, the safety filter, failures.

A :class:`~tocc_env.simulation.CoverageSim` whose scenario has point robots that never fail
(``dynamics="single_integrator"``, ``safety="none"``, no ``failures`` and no ``failure_rate``)
has no team and steps exactly as before. Otherwise each step goes through the stages here, in
order: the policy's actions become planar commands, the safety filter changes them as little as
it must, the motion integrates them over the step (exact arcs for unicycles), accidents fly their
dispatched robots, and the robots whose failure time falls inside the step stop there.
"""

from __future__ import annotations

import math

import numpy as np

from tocc_env.dynamics import _advance
from tocc_env.failures import FailureSchedule
from tocc_env.incidents import IncidentManager
from tocc_env.safety import BarrierFilter
from tocc_env.scenario import Scenario
from tocc_env.unicycle import (
    DEFAULT_LOOKAHEAD,
    _advance_unicycle,
    lookahead_velocity,
    unicycle_actions,
)

# m/s: well above the filter's 1e-3 m/s tightening of the speed limits (a smaller speed set would
# be empty once tightened, and every step near a failed robot unsolvable), well below any robot's.
_FAILED_SPEED = 0.05


def needs_team(scenario: Scenario) -> bool:
    """Whether ``scenario``'s robots need a :class:`RobotTeam` (anything but ideal points)."""
    return (scenario.dynamics != "single_integrator" or scenario.safety != "none"
            or scenario.may_fail)


class RobotTeam:
    """The robots of one episode beyond ideal points: headings, the safety filter, failures.

    Unicycles:
        ``headings`` (N,) rad, drawn uniformly in [−π, π) at reset unless given. Actions are
        (linear speed fraction of v_i, turn rate fraction of ``max_turn_rate``), integrated as
        exact arcs (:func:`~tocc_env.unicycle.advance_unicycle`).

    Safety filter (``safety="barrier"``):
        One :class:`~tocc_env.safety.BarrierFilter` QP per step over the robots close enough
        to matter. Single integrators are filtered on their velocity; unicycles on the planar
        velocity of a point ``lookahead`` ahead of the axle, with radii grown by the lookahead,
        and mapped back to unicycle actions. Failed robots are obstacles that do not move
        (see :meth:`_barrier`).
        ``unsolved_steps`` counts the steps whose QP failed (the filter's fallback then stops
        the robots in conflict); ``filtered_steps`` those in which it changed a command.

    Failures:
        A :class:`~tocc_env.failures.FailureSchedule`. A robot failing at τ inside a step stops
        at the point it had reached at τ (its position interpolated along the step) and stays
        there; an accident it was flying to goes back to the queue.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator,
                 headings: np.ndarray | None = None):
        sc = self.scenario = scenario
        n = sc.n_robots
        self.unicycle = sc.dynamics == "unicycle"
        if self.unicycle:
            self.headings = (rng.uniform(-math.pi, math.pi, size=n) if headings is None
                             else np.array(headings, dtype=float))
        else:
            self.headings = None
        self.lookahead = DEFAULT_LOOKAHEAD
        self.filter = self._barrier(np.ones(n, dtype=bool)) if sc.safety == "barrier" else None
        # A child stream of its own, spawned only when drawn from, so that scenarios without a
        # failure rate keep every other draw as it was.
        self.schedule = (FailureSchedule(sc, rng.spawn(1)[0] if sc.failure_rate > 0 else None)
                         if sc.may_fail else None)
        self.unsolved_steps = 0
        self.filtered_steps = 0
        self.failed_now: list[int] = []

    def _barrier(self, alive: np.ndarray) -> BarrierFilter:
        """The filter for the robots ``alive`` now: a failed robot is a fixed obstacle.

        A failed robot gets a top speed of ``_FAILED_SPEED``, so the filter leaves every pair's
        avoidance to the robot that still moves; but the filter's model lets it move that fast,
        drift with d (and a failed unicycle's lookahead point turn, up to ℓ·ω_max), while it
        stands still. That error, e m per step, is covered by a margin of e/γ (a few cm): the
        clearance then never falls below 0.
        """
        sc = self.scenario
        speeds = np.where(alive, sc.speeds_array, _FAILED_SPEED)
        slip = (sc.disturbance + _FAILED_SPEED
                + (self.lookahead * sc.max_turn_rate if self.unicycle else 0.0))
        gamma = 0.5
        margin = 1e-3 if alive.all() else 1e-3 + slip * sc.step_period / gamma
        return BarrierFilter(speeds, sc.robot_radius, sc.step_period, gamma=gamma, margin=margin,
                             side=sc.side,
                             lookahead=self.lookahead if self.unicycle else None,
                             max_turn_rate=sc.max_turn_rate if self.unicycle else None)

    @property
    def alive(self) -> np.ndarray:
        """(N,) bool: robots that have not failed."""
        return (np.ones(self.scenario.n_robots, dtype=bool) if self.schedule is None
                else self.schedule.alive)

    def step(self, actions: np.ndarray, positions: np.ndarray, t: float, end: float,
             incidents: IncidentManager | None
             ) -> tuple[np.ndarray, np.ndarray, tuple]:
        """One env step from time ``t`` to ``end`` (the sim's exact step times):
        ``(positions, velocity, accidents reached)``."""
        sc = self.scenario
        period = sc.step_period
        n = sc.n_robots
        speeds = sc.speeds_array
        drift = sc.disturbance_displacement(t, period)
        alive = self.alive
        velocity, moved = np.empty((n, 2)), np.empty((n, 2))
        if self.unicycle:
            act = actions.copy()
            act[~alive] = 0.0
            if self.filter is not None:
                act = self._filter_unicycle(act, positions, drift)
                act[~alive] = 0.0
            headings = np.empty(n)
            _advance_unicycle(act, speeds, sc.max_turn_rate, True, positions, self.headings,
                              period, drift, sc.side, velocity, moved, headings)
            headings[~alive] = self.headings[~alive]
            self.headings = headings
        else:
            _advance(actions, speeds, True, sc.saturate, positions, period, drift, n, sc.side,
                     velocity, moved)
            velocity[~alive] = 0.0
            if self.filter is not None:
                velocity = self._filter(positions, velocity, drift)
                velocity[~alive] = 0.0
                _advance(velocity, speeds, False, False, positions, period, drift, n, sc.side,
                         velocity, moved)
        reached: tuple = ()
        if incidents is not None:
            moved, velocity, reached = incidents.advance(positions, velocity, t, period)
        moved[~alive] = positions[~alive]   # a failed robot does not drift either
        velocity[~alive] = 0.0
        self.failed_now = []
        if self.schedule is not None:
            for tau, i in self.schedule.due(t, end):
                moved[i] = positions[i] + (moved[i] - positions[i]) * ((tau - t) / period)
                velocity[i] = 0.0
                if incidents is not None:
                    incidents.fail(i, moved, end)
                self.failed_now.append(i)
            if self.failed_now and self.filter is not None:
                self.filter = self._barrier(self.alive)
        return moved, velocity, reached

    def _filter(self, positions: np.ndarray, velocity: np.ndarray, drift: np.ndarray,
                headings: np.ndarray | None = None) -> np.ndarray:
        result = self.filter.filter(positions, velocity, drift=drift, headings=headings)
        self.unsolved_steps += not result.solved
        self.filtered_steps += result.changed
        return result.u

    def _filter_unicycle(self, act: np.ndarray, positions: np.ndarray, drift: np.ndarray
                         ) -> np.ndarray:
        sc = self.scenario
        speeds = sc.speeds_array
        planar = lookahead_velocity(act, self.headings, speeds, sc.max_turn_rate, self.lookahead)
        safe = self._filter(positions, planar, drift, self.headings)
        if np.array_equal(safe, planar):
            return act
        out = unicycle_actions(safe, self.headings, speeds, sc.max_turn_rate, self.lookahead)
        unchanged = (safe == planar).all(axis=1)
        out[unchanged] = act[unchanged]   # robots the filter left alone keep their exact action
        return out

"""Robot failures: when each robot of an episode fails, from the scenario's list and rate.

A failed robot stops for good where it is, leaves the partition (the team re-covers without it)
and, in the PettingZoo env, the agent set. The times are drawn once per episode at reset, so the
same seed gives the same failures whatever ``dt`` and ``frame_skip`` are.
"""

from __future__ import annotations

import math

import numpy as np

from tocc_env.scenario import Scenario


class FailureSchedule:
    """The failure time of every robot in one episode (``math.inf``: it never fails).

    Listed failures (``scenario.failures``) fail at their time. With ``scenario.failure_rate``
    λ > 0 every robot also draws an exponential time of rate λ from ``rng`` (a robot fails at the
    earlier of the two), so over an episode of length T a robot fails with probability
    1 − exp(−λT).

    Args:
        scenario: the world (its ``failures``, ``failure_rate`` and team size).
        rng: the stream the random failure times come from; needed when ``failure_rate`` > 0.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None):
        n = scenario.n_robots
        times = np.full(n, math.inf)
        if scenario.failure_rate > 0:
            if rng is None:
                raise ValueError("a failure_rate > 0 needs a random generator (rng) to draw "
                                 "failure times from")
            times = rng.exponential(1.0 / scenario.failure_rate, size=n)
        for t, robot in scenario.failures:
            times[robot] = min(times[robot], t)
        self.times = times
        self.failed = np.zeros(n, dtype=bool)

    def due(self, start: float, end: float) -> list[tuple[float, int]]:
        """The failures in (start, end], as (time, robot) in order of time, marked failed."""
        hit = np.flatnonzero(~self.failed & (self.times > start) & (self.times <= end))
        order = hit[np.argsort(self.times[hit], kind="stable")]
        self.failed[order] = True
        return [(float(self.times[i]), int(i)) for i in order]

    @property
    def alive(self) -> np.ndarray:
        """(N,) bool: robots that have not failed (a new array)."""
        return ~self.failed

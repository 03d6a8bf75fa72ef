"""Phase 2 of the task: accidents, dispatch of the robot that gets there first, response times.

:class:`IncidentManager` runs the accident process and the dispatch state machine inside
:class:`~tocc_env.simulation.CoverageSim`; :class:`Accident` is one record of its log and
:func:`summarize` reduces a log to the response-time figures that tables report.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from tocc_env._validation import point
from tocc_env.dynamics import integrate
from tocc_env.scenario import Scenario

__all__ = ["Accident", "IncidentManager", "summarize"]

_COVERING, _FLYING, _ON_SITE = 0, 1, 2
_TIME_TOL = 1e-10  # s: tolerance on arrival times, and slack on dwell ends


@dataclass(frozen=True)
class Accident:
    """One accident and how it was answered (times in s, lengths in m).

    Attributes:
        time: when it occurred.
        position: the site (x, y) in Q.
        robot: index of the robot sent; ``None`` while it waits for a free robot.
        dispatch_time: when that robot was sent (``time`` unless every robot was away).
        distance: ‖p_robot − site‖ when the robot was sent (in a world with obstacles, the
            length of its shortest path in free space).
        arrival_time: when the robot reached the site; ``None`` until then.
        response_time: ``arrival_time − time``; ``None`` until the robot arrives.
    """

    time: float
    position: tuple[float, float]
    robot: int | None = None
    dispatch_time: float | None = None
    distance: float | None = None
    arrival_time: float | None = None
    response_time: float | None = None

    @property
    def resolved(self) -> bool:
        """Whether a robot has reached the site."""
        return self.response_time is not None

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-safe)."""
        out = asdict(self)
        out["position"] = list(self.position)
        return out


def summarize(log: Iterable[Accident]) -> dict[str, float | int]:
    """Response-time summary of an accident log.

    Returns ``count`` (accidents that occurred), ``resolved`` (those reached), and over the
    reached ones the ``mean``, 95th percentile ``p95`` and ``worst`` response time, s (NaN when
    none was reached). Accidents still open at the end of an episode are left out of the times.
    """
    log = list(log)
    times = np.array([a.response_time for a in log if a.resolved], dtype=float)
    if times.size == 0:
        return {"count": len(log), "resolved": 0, "mean": math.nan, "p95": math.nan,
                "worst": math.nan}
    return {"count": len(log), "resolved": int(times.size), "mean": float(times.mean()),
            "p95": float(np.percentile(times, 95)), "worst": float(times.max())}


class IncidentManager:
    """The accident process and the dispatch state machine of one episode (phase 2).

    Process:
        Accidents arrive as a Poisson process of rate λ = ``scenario.accident_rate`` per second.
        The gaps between occurrences are exponential draws, so occurrence times fall anywhere
        inside an env step (uniformly, given how many fall in it) and the same seed gives the
        same accidents whatever ``dt`` and ``frame_skip`` are. The site of an accident at time τ
        is drawn exactly from ψ(·, τ) (:meth:`~tocc_env.risk.RiskField.sample`). :meth:`add`
        injects one by hand at the current time.

    Dispatch:
        At occurrence the *available* robot (not already dispatched) with the least time
        ‖p_i(τ) − q‖ / v_i goes, i.e. the owner of q in the generalized Voronoi partition of the
        available robots, with positions taken at the instant τ inside the step (ties go to the
        lowest index, as in the partition). When every robot is away the accident waits in a
        FIFO queue; at the end of each step the oldest waiting accidents take the freed robots,
        and their response times still count from occurrence.

    Flight:
        A dispatched robot ignores its policy's action. The points it can reach τ seconds after
        leaving p at time s form the disc of radius v_i·τ about p + D(s, τ), D = ∫ d, so its
        least arrival time T solves ‖q − p − D(s, T)‖ = v_i·T (a fixed point, found by iteration:
        it is a contraction because ‖d‖ < v_i), and the constant command
        u = (q − p − D(s, T)) / T, of norm v_i, arrives at exactly T: the controller is exact for
        the known disturbance. T is solved afresh every step (which also corrects for a clip at
        the border of Q). If T falls inside the step the robot arrives at s + T and holds the
        site for the rest of it. Response time = arrival − occurrence.

    Obstacles:
        In a geodesic scenario (obstacles, or an area other than Q) accidents happen only in
        free space: :meth:`add` refuses a site inside an obstacle or outside the area, and the
        random sites come from ψ, which is zero outside free space. Arrival times are
        d_free(p_i, q) / v_i, the shortest free-space path over the speed, both for choosing
        the robot (so an accident with no available robot in its piece of free space waits)
        and for the flight: the robot sent follows the corners of its shortest path
        (:meth:`~tocc_env.geometry.FreeSpace.shortest_path` from where it is when sent), leg by
        leg at top speed, each leg flown as above (exact for the disturbance), turning at a
        corner within a step when it gets there. Without a disturbance the response time is
        d_free / v_i. A disturbance can push it off a leg: a move that would cross a wall slides
        along it (:meth:`~tocc_env.geometry.FreeSpace.slide`), and a robot that has lost sight
        of its next corner plans its path afresh from where it is. :attr:`flown` marks the
        robots whose positions :meth:`advance` set this way: their step may turn a corner, so
        the caller must not slide them again (it slides the covering robots' moves).

    Failures:
        A failed robot (:meth:`fail`) is never sent; if it fails on its way, its accident goes
        back to the head of the queue.

    Dwell:
        The robot stays ``scenario.dwell_time`` on site, holding against d, and returns to
        coverage at the end of the step in which its dwell ends: its policy's action applies
        again from the next step.

    ``dispatched`` (N,) is True from dispatch to return. ``log`` lists every accident of the
    episode in order of occurrence; a record is replaced (records are frozen) when a robot is
    sent and when it arrives.

    Args:
        scenario: the world (its ``accident_rate``, ``dwell_time``, speeds, disturbance, ψ).
        rng: the stream accidents are drawn from; needed when ``accident_rate`` > 0.

    Raises:
        ValueError: if the disturbance is as fast as a robot (|d| >= min v_i): that robot
            could not be sure to reach a site.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None):
        speeds = scenario.speeds_array
        if scenario.disturbance >= speeds.min():
            raise ValueError(
                f"dispatch needs every robot faster than the disturbance, |d| = "
                f"{scenario.disturbance} m/s, but the slowest robot's top speed is "
                f"{speeds.min()} m/s: it could not be sure to reach an accident")
        if scenario.accident_rate > 0 and rng is None:
            raise ValueError("an accident_rate > 0 needs a random generator (rng) to draw "
                             "accidents from")
        self.scenario = scenario
        self._rng = rng
        self._speeds = speeds
        self._weights = 1.0 / (speeds * speeds)
        n = scenario.n_robots
        self._phase = np.zeros(n, dtype=np.int8)
        self._job = np.full(n, -1, dtype=np.int64)      # log index of each robot's accident
        self._release = np.zeros(n)                     # end of each on-site robot's dwell
        self.dispatched = np.zeros(n, dtype=bool)
        self.failed = np.zeros(n, dtype=bool)
        self.log: list[Accident] = []
        self._queue: deque[int] = deque()
        # Geodesic worlds: the free space, and each flying robot's corners still ahead.
        self._free = scenario.free_space if scenario.geodesic else None
        self._legs: list[np.ndarray | None] = [None] * n
        self._slip = np.zeros((n, 2))   # how far walls moved each flown robot this step
        self.flown = np.zeros(n, dtype=bool)
        self._next = self._gap()

    # ---- public --------------------------------------------------------------------------------
    def add(self, position: Any, t: float, positions: np.ndarray) -> Accident:
        """Inject an accident at ``position`` occurring at time ``t``, robots at ``positions``.

        The robot sent (if any is available) starts flying at the next step.

        Raises:
            ValueError: if ``position`` is not a finite point of Q = [0, side]², or (in a
                world with obstacles) not in free space: inside an obstacle or outside the area.
        """
        x, y = point(position, "accident position")
        sc = self.scenario
        side = sc.side
        if not (0.0 <= x <= side and 0.0 <= y <= side):
            raise ValueError(f"accident position ({x}, {y}) is outside Q = [0, {side}]²; "
                             f"allowed: 0 <= x, y <= {side}")
        if self._free is not None:
            where = sc.where_blocked((x, y))
            if where:
                raise ValueError(f"accident position ({x}, {y}) is {where}: accidents happen "
                                 f"in free space")
        k = self._occur(t, (x, y))
        if self._dispatch(k, positions, t) is None:
            self._queue.append(k)
        return self.log[k]

    def advance(self, positions: np.ndarray, velocity: np.ndarray, t: float, period: float
                ) -> tuple[np.ndarray, np.ndarray, tuple[Accident, ...]]:
        """One env step from time ``t``: robots at ``positions`` (N, 2) under the commanded
        ``velocity`` (N, 2) m/s, dispatched robots overriding theirs.

        Returns the new positions, the velocity actually commanded (for a robot dispatched
        during the step: its mean over the step; a wall's push on a flown robot is not part of
        it) and the accidents reached during the step.

        In a geodesic scenario the covering robots' positions are returned as the dynamics
        move them, for the caller to slide along walls; the robots in :attr:`flown` are already
        where their free-space flight leaves them and must be kept as they are.
        """
        sc = self.scenario
        end = t + period
        new = integrate(positions, velocity, sc, t, period)
        velocity = velocity.copy()
        moved = self.dispatched.copy()
        reached: list[Accident] = []
        if self._free is not None:
            self._slip[:] = 0.0
        for i in np.flatnonzero(moved):
            self._move(i, positions[i], t, period, new, reached)
        while self._next < end:
            tau = self._next
            self._next = tau + self._gap()
            k = self._occur(tau, tuple(float(c) for c in sc.risk.sample(self._rng, tau, 1)[0]))
            # Robots still covering are on their zero-order-hold path at tau.
            here = integrate(positions, velocity, sc, t, tau - t)
            if self._free is not None:   # ... stopped by the walls as the caller's slide will
                here = self._free.slide(positions, here)
            i = self._dispatch(k, here, tau)
            if i is None:
                self._queue.append(k)
            else:
                moved[i] = True
                self._move(i, here[i], tau, end - tau, new, reached)
        self.flown = moved.copy()
        if moved.any():
            velocity[moved] = (new[moved] - positions[moved]
                               - sc.disturbance_displacement(t, period)) / period
            if self._free is not None:   # a wall's push is not part of the command
                velocity[moved] -= self._slip[moved] / period
        back = (self._phase == _ON_SITE) & (self._release <= end + _TIME_TOL)
        if back.any():
            self._phase[back] = _COVERING
            self._job[back] = -1
            self.dispatched[back] = False
        if self._queue:
            if self._free is not None:   # covering robots where the caller's slide puts them
                slid = self._free.slide(positions, new)
                slid[moved] = new[moved]
                self._drain(slid, end)
            else:
                self._drain(new, end)
        return new, velocity, tuple(reached)

    def fail(self, robot: int, positions: np.ndarray, t: float) -> None:
        """Robot ``robot`` has failed, the team at ``positions`` at time ``t``: it is never sent
        again, and an accident it was flying to goes back to the head of the queue (its
        response time still counts from occurrence) for the first robot available."""
        self.failed[robot] = True
        k = self._job[robot]
        if k >= 0 and self._phase[robot] == _FLYING:
            self._queue.appendleft(int(k))
        self._phase[robot] = _COVERING
        self._job[robot] = -1
        self._legs[robot] = None
        self.dispatched[robot] = False
        self._drain(positions, t)

    def _drain(self, positions: np.ndarray, t: float) -> None:
        """Send the oldest waiting accidents to the robots available at time ``t``; one that
        no available robot can reach (another piece of free space) keeps its place."""
        skipped: deque[int] = deque()
        while self._queue and not (self.dispatched | self.failed).all():
            k = self._queue.popleft()
            if self._dispatch(k, positions, t) is None:
                skipped.append(k)
        if skipped:
            skipped.extend(self._queue)
            self._queue = skipped

    def assignment(self, robot: int) -> Accident | None:
        """The accident ``robot`` is answering, or ``None`` while it covers."""
        k = self._job[robot]
        return self.log[k] if k >= 0 else None

    def assignments(self) -> np.ndarray:
        """(N,) int64: per robot, the index in :attr:`log` of the accident it answers, −1 while
        it covers (a copy)."""
        return self._job.copy()

    def open_sites(self) -> np.ndarray:
        """(K, 2) sites of the accidents not yet handled: waiting, robot on its way or on site."""
        ks = list(self._queue) + [int(k) for k in self._job if k >= 0]
        return np.array([self.log[k].position for k in ks], dtype=float).reshape(-1, 2)

    # ---- the state machine ---------------------------------------------------------------------
    def _gap(self) -> float:
        """Time to the next Poisson occurrence."""
        rate = self.scenario.accident_rate
        return self._rng.exponential(1.0 / rate) if rate > 0 else math.inf

    def _occur(self, t: float, site: tuple[float, float]) -> int:
        self.log.append(Accident(time=float(t), position=site))
        return len(self.log) - 1

    def _dispatch(self, k: int, positions: np.ndarray, t: float) -> int | None:
        """Send the fastest-arriving available robot to accident ``k``; ``None`` (the caller
        queues it) when no available robot can get there."""
        site = np.array(self.log[k].position)
        if self._free is not None:
            return self._dispatch_free(k, site, positions, t)
        d = positions - site
        # Squared times in the partition kernel's order of operations, so both agree on ties.
        t2 = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) * self._weights
        t2[self.dispatched | self.failed] = np.inf
        i = int(np.argmin(t2))
        if not math.isfinite(t2[i]):
            return None
        self._send(i, k, t, float(math.hypot(d[i, 0], d[i, 1])))
        return i

    def _dispatch_free(self, k: int, site: np.ndarray, positions: np.ndarray, t: float
                       ) -> int | None:
        """:meth:`_dispatch` by free-space arrival times d_free(p_i, q) / v_i."""
        free = self._free
        away = self.dispatched | self.failed
        dist = np.full(len(positions), np.inf)
        for i in np.flatnonzero(~away):
            dist[i] = free.distance(positions[i], site)
        t2 = dist * dist * self._weights
        i = int(np.argmin(t2))
        if not math.isfinite(t2[i]):
            return None
        self._legs[i] = free.shortest_path(positions[i], site)[1:]
        self._send(i, k, t, float(dist[i]))
        return i

    def _send(self, i: int, k: int, t: float, distance: float) -> None:
        self._phase[i] = _FLYING
        self._job[i] = k
        self.dispatched[i] = True
        self.log[k] = replace(self.log[k], robot=i, dispatch_time=float(t), distance=distance)

    def _move(self, i: int, p: np.ndarray, s: float, duration: float, new: np.ndarray,
              reached: list[Accident]) -> None:
        """Robot ``i``'s motion from ``p`` at time ``s`` for ``duration``: writes ``new[i]``."""
        k = self._job[i]
        site = np.array(self.log[k].position)
        if self._phase[i] == _ON_SITE:
            new[i] = site
            return
        if self._free is not None:
            self._move_free(i, k, np.array(p, dtype=float), s, duration, new, reached)
            return
        sc = self.scenario
        lead = self._arrival_time(site - p, s, self._speeds[i])
        if lead <= duration:
            new[i] = site
            self._arrive(i, k, s + lead, reached)
            return
        u = (site - p - sc.disturbance_displacement(s, lead)) / lead
        new[i] = np.clip(p + u * duration + sc.disturbance_displacement(s, duration),
                         0.0, sc.side)

    def _arrive(self, i: int, k: int, arrival: float, reached: list[Accident]) -> None:
        self._phase[i] = _ON_SITE
        self._release[i] = arrival + self.scenario.dwell_time
        self._legs[i] = None
        record = replace(self.log[k], arrival_time=arrival,
                         response_time=arrival - self.log[k].time)
        self.log[k] = record
        reached.append(record)

    def _move_free(self, i: int, k: int, p: np.ndarray, s: float, duration: float,
                   new: np.ndarray, reached: list[Accident]) -> None:
        """:meth:`_move` in a geodesic world: leg by leg along the corners of the shortest
        free-space path, each leg flown in its least time against the disturbance."""
        sc, free = self.scenario, self._free
        legs = self._legs[i]
        if legs is None or not free.in_sight(p, legs[0]):
            # Pushed off its path (or sent without one): plan afresh from where it is.
            legs = free.shortest_path(p, np.array(self.log[k].position))[1:]
        speed = self._speeds[i]
        while True:
            corner = legs[0]
            lead = self._arrival_time(corner - p, s, speed)
            if lead <= duration:
                p, s, duration = corner, s + lead, duration - lead
                legs = legs[1:]
                if not len(legs):   # the last corner is the site
                    new[i] = p
                    self._arrive(i, k, s, reached)
                    return
                continue
            u = (corner - p - sc.disturbance_displacement(s, lead)) / lead
            end = p + u * duration + sc.disturbance_displacement(s, duration)
            if not free.in_sight(p, end):   # the disturbance pushes it into a wall
                slid = free.slide(p[None], end[None])[0]
                self._slip[i] = slid - end
                end = slid
            new[i] = end
            self._legs[i] = legs
            return

    def _arrival_time(self, offset: np.ndarray, s: float, speed: float) -> float:
        """Least T with ‖offset − D(s, T)‖ = speed·T: the flight time to a site at ``offset``."""
        distance = math.hypot(offset[0], offset[1])
        sc = self.scenario
        if sc.disturbance == 0.0 or distance == 0.0:
            return distance / speed
        # T ↦ ‖offset − D(s, T)‖ / speed is a contraction (slope at most |d| / v < 1): iterate
        # it from the undisturbed flight time. An iterate's error is at most L / (1 − L) times
        # its last change.
        lipschitz = sc.disturbance / speed
        slack = _TIME_TOL * (1.0 - lipschitz) / lipschitz
        lead = distance / speed
        while True:
            e = offset - sc.disturbance_displacement(s, lead)
            nxt = math.hypot(e[0], e[1]) / speed
            if abs(nxt - lead) <= slack:
                return nxt
            lead = nxt

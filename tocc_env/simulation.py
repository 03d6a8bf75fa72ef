"""``CoverageSim``: the array-level core shared by the PettingZoo and Gymnasium shells.

It holds the state (positions, time, the current partition), advances it by one env step from an
(N, 2) action array, and produces the (N, D) observation block, the (N,) rewards and per-robot
statistics. The env classes only translate to and from their APIs (dicts, spaces, seeding).

A step makes two compiled calls: the motion (as :func:`~tocc_env.dynamics.advance`), then ψ, the
partition, H_t and the observation block together (``_refresh``), because for the paper's four
robots entering compiled code, not the arithmetic, was what the glue around the kernel cost.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from numba import njit

from tocc_env._validation import positive_float
from tocc_env.dynamics import _advance
from tocc_env.geodesic import _descent, _partition, cell_stats, kernel_arguments
from tocc_env.geometry import FreeSpace
from tocc_env.incidents import Accident, IncidentManager
from tocc_env.observation import ObservationLayout, _fill
from tocc_env.partition import (
    _ALL_ACTIVE,
    CellStats,
    _core_parallel,
    _core_serial,
    _message,
    _tile_coords,
    _uses_parallel,
    partition,
)
from tocc_env.risk import _apply_layers, _separable_grid
from tocc_env.robots import RobotTeam, needs_team
from tocc_env.safety import separation
from tocc_env.scenario import Scenario
from tocc_env.scenarios import RandomizedFamily
from tocc_env.sensing import LimitedCells, limited_cells
from tocc_env.unicycle import DEFAULT_LOOKAHEAD

REWARDS = ("team", "marginal", "cell")


@njit(cache=True)
def _team_summary(cost, mass):
    """``H_t`` and ``sqrt(H_t / M)`` (0 where M = 0) of one team, summed robot by robot."""
    h = 0.0
    m = 0.0
    for i in range(cost.shape[0]):
        h += cost[i]
        m += mass[i]
    return h, math.sqrt(h / m) if m > 0 else 0.0


@njit(cache=True)
def _summaries(cost, mass, time_cost, rms):
    for b in range(cost.shape[0]):
        h, r = _team_summary(cost[b], mass[b])
        time_cost[b] = h
        rms[b] = r


# Not cached: numba's cache would not see edits to the functions it calls, which live in other
# modules (a stale copy of an old kernel would run), and a cached function that calls a parallel
# one crashes when loaded from the cache (numba issue 8578). Compiling it costs about a second,
# once per process.
@njit
def _refresh(axis, centers, amplitudes, inv_two_sigma2, base, density, positions, speeds, h, co,
             active, do_marg, parallel, off, on, labels, obs, side, elapsed, prev, period,
             dispatched, k):
    """One world's ψ on the grid, its partition (on both cores if ``parallel``), H_t and the
    fixed observation entries: the compiled pieces of :class:`~tocc_env.risk.RiskField`,
    :func:`~tocc_env.partition.partition` and :class:`~tocc_env.observation.ObservationLayout`
    in one call. For a few robots, entering compiled code four times cost a fifth of a step.
    ``off`` and ``on`` are False and True: as literals, they would make numba compile the
    partition kernel a second time, specialised on the constants. The kernel does not check ψ:
    a :class:`~tocc_env.risk.RiskField` makes it finite and non-negative."""
    _separable_grid(axis, centers, amplitudes, inv_two_sigma2, base, density)
    if parallel:
        code, sums, cen, adj, pairs = _core_parallel(positions, speeds, density, h, co, co,
                                                     active, do_marg, off, on, labels, off)
    else:
        code, sums, cen, adj, pairs = _core_serial(positions, speeds, density, h, co, co, active,
                                                   do_marg, off, on, labels, off)
    time_cost, rms = _team_summary(sums[1], sums[0])
    if code == 0:
        _fill(obs, positions, speeds, side, elapsed, cen, prev, period, sums[0], sums[1], adj,
              dispatched, k)
    return code, sums, cen, adj, pairs, time_cost, rms


# Not cached, as _refresh.
@njit
def _refresh_world(axis, centers, amplitudes, inv_two_sigma2, base, static, keep, density,
                   positions, speeds, cells, table, box, tmin, casts, edges, verts, corners, near,
                   active, do_marg, off, labels, dA, descent, obs, side, elapsed, prev, period,
                   dispatched, k):
    """:func:`_refresh` for a world with obstacles: ψ with its layers (as
    :meth:`~tocc_env.risk.RiskField.grid`: φ and objects, plus the static layer, times the
    free-space mask), the geodesic kernel (:func:`~tocc_env.geodesic.geodesic_partition`'s),
    the descent points into ``descent``, H_t and the fixed observation entries. ``static`` and
    ``keep`` are empty where the field has no such layer; ``off`` is False (see _refresh)."""
    _separable_grid(axis, centers, amplitudes, inv_two_sigma2, base, density)
    _apply_layers(density, static, keep)
    code, sums, cen, adj, pairs, gradient = _partition(
        positions, speeds, density, cells, table, box, tmin, casts, edges, verts, corners, near,
        active, do_marg, off, labels, dA)
    time_cost, rms = _team_summary(sums[3], sums[0])
    if code == 0:
        _descent(positions, speeds, sums[0], gradient, descent)
        _fill(obs, positions, speeds, side, elapsed, descent, prev, period, sums[0], sums[3], adj,
              dispatched, k)
    return code, sums, cen, adj, pairs, gradient, time_cost, rms


class CoverageSim:
    """One coverage world: scenario (or a family resampled at reset), state, partition, rewards.

    Phase 2 (accidents, dispatch, response times) lives in ``self.incidents``, an
    :class:`~tocc_env.incidents.IncidentManager` created at reset when the scenario's
    ``accident_rate`` is > 0, or by the first :meth:`add_accident`; it is ``None`` otherwise.
    """

    def __init__(self, scenario: Scenario | RandomizedFamily, *, reward: str = "team",
                 reward_scale: float = 1e4, n_neighbors: int = 4, risk_patch: int = 0,
                 risk_map: int = 0, risk_rate: bool = False):
        self.family, self.scenario, self.reward_scale, self.layout = configure(
            scenario, reward, reward_scale, n_neighbors, risk_patch, risk_map, risk_rate)
        self.reward = reward
        self.n = self.scenario.n_robots
        self.positions = np.zeros((self.n, 2))
        self.time = 0.0
        self.steps = 0
        self.stats: CellStats | None = None
        self.time_cost = 0.0
        self.rms_response_time = 0.0
        self.density: np.ndarray | None = None
        self._prev_centroids = np.zeros((self.n, 2))
        self.velocity = np.zeros((self.n, 2))
        self.incidents: IncidentManager | None = None
        self.resolved: tuple[Accident, ...] = ()   # accidents reached during the last step
        self._idle = np.zeros(self.n, dtype=bool)
        self._incident_rng: np.random.Generator | None = None
        self.team: RobotTeam | None = None
        self.limited: LimitedCells | None = None
        self._descent: np.ndarray | None = None   # the descent points, with obstacles
        self._free: FreeSpace | None = None   # with obstacles (a lookup hashes every vertex)

    # ---- state transitions ---------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, positions: np.ndarray | None = None) -> np.ndarray:
        self.scenario, start = draw_world(
            self.scenario if self.family is None else self.family, rng, positions)
        sc = self.scenario
        # A child stream: accidents never shift the draws of start positions or worlds.
        self._incident_rng = rng.spawn(1)[0] if sc.accident_rate > 0 else None
        self.incidents = IncidentManager(sc, self._incident_rng) if self._incident_rng else None
        self.team = RobotTeam(sc, rng) if needs_team(sc) else None
        self._enter(start, 0)
        self._prev_centroids = self.observed_centroids.copy()
        return self.observations()

    def restore(self, positions: np.ndarray, steps: int, prev_centroids: np.ndarray,
                velocity: np.ndarray) -> np.ndarray:
        """Put this world into a phase-1 state reached elsewhere and return its observations.

        For a fixed scenario without accidents: ``positions`` (N, 2) after ``steps`` env steps,
        ``prev_centroids`` (N, 2) the centroids one step earlier, ``velocity`` (N, 2) the last
        command. :meth:`~tocc_env.vector_env.BatchedCoverageSim.world` hands out its worlds so.
        """
        sc = self.scenario
        if self.family is not None or sc.accident_rate > 0 or needs_team(sc):
            raise ValueError("restore() needs a fixed scenario of point robots without accidents "
                             "or failures (accident_rate = 0, dynamics 'single_integrator', safety "
                             "'none', no failures): a family, accidents in flight, headings or "
                             "failure times carry state it cannot set")
        self.incidents, self._incident_rng = None, None
        self._enter(np.array(positions, dtype=float), steps)
        self._prev_centroids = np.array(prev_centroids, dtype=float)
        self.velocity = np.array(velocity, dtype=float)
        return self.observations()

    def _enter(self, positions: np.ndarray, steps: int) -> None:
        sc = self.scenario
        self.positions = positions
        self.steps = steps
        self.time = steps * sc.step_period
        self._speeds = sc.speeds_array
        self._free = sc.free_space if sc.geodesic else None
        self.resolved = ()
        self.limited = None
        n = sc.resolution
        self.density = np.empty((n, n))
        h = sc.side / n
        self._grid = (h, _tile_coords(n, h, np.float64)[0], _uses_parallel(n))
        self._update()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Advance one env step under ``actions`` (N, 2), fractions of each robot's top speed."""
        sc = self.scenario
        period = sc.step_period
        # advance()'s own checks, reduced to what the sim's arrays leave open (its positions and
        # speeds are its own float64 arrays): a fifth of the motion's cost at every step.
        act = np.ascontiguousarray(actions, dtype=np.float64)
        if act.shape != self.positions.shape:
            raise ValueError(f"actions must have shape {self.positions.shape}, got {act.shape}")
        before = self.positions
        if self.team is not None:
            self.positions, self.velocity, self.resolved = self.team.step(
                act, self.positions, self.time, (self.steps + 1) * period, self.incidents)
        else:
            self.velocity, moved = np.empty((self.n, 2)), np.empty((self.n, 2))
            _advance(act, self._speeds, True, sc.saturate, self.positions, period,
                     sc.disturbance_displacement(self.time, period), self.n, sc.side,
                     self.velocity, moved)
            if self.incidents is None:
                self.positions = moved
            else:
                self.positions, self.velocity, self.resolved = self.incidents.advance(
                    self.positions, self.velocity, self.time, period)
        if sc.geodesic:
            # Walls stop and deflect the covering robots; dispatched ones already flew their
            # free-space paths (corners can fall within the step, where a slide would stop them).
            slid = self._free.slide(before, self.positions)
            if self.incidents is not None:
                slid[self.incidents.flown] = self.positions[self.incidents.flown]
            self.positions = slid
        self.steps += 1
        # Whole steps times the period, not a running sum, so t stays exact over long episodes.
        self.time = self.steps * period
        self._prev_centroids = self.observed_centroids
        obs = self._update()
        return obs, self.rewards(), self.steps >= sc.max_steps

    def _update(self) -> np.ndarray:
        """ψ, the partition and H_t at the current state, and the observations as
        :meth:`observations` builds them (with the previous centroids as they are now)."""
        sc, layout = self.scenario, self.layout
        active = self._covering()
        marginal = self.reward == "marginal"
        obs = np.empty((self.n, layout.size), dtype=np.float32)
        if sc.geodesic or sc.static_risk:
            self._update_world(obs, active, marginal)
        else:
            h, co, parallel = self._grid
            labels = np.empty(self.density.shape, dtype=np.int32)
            code, sums, cen, adj, pairs, self.time_cost, self.rms_response_time = _refresh(
                *sc.risk.grid_arguments(self.time), self.density, self.positions, self._speeds,
                h, co, _ALL_ACTIVE if active is None else active, marginal, parallel, False, True,
                labels, obs, sc.side, self.time / sc.horizon, self._prev_centroids,
                sc.step_period, self.dispatched, layout.n_neighbors)
            if code:
                raise ValueError(_message(code))
            self.stats = CellStats(sums[0], cen, sums[1], pairs, adj, labels,
                                   sums[2] if marginal else None)
        labels = self.stats.labels
        if sc.range_limited:
            return self._limited_observations(obs)
        if layout.patch:
            obs[:, layout.slices["risk_patch"]] = layout.patches(self.positions, sc.side,
                                                                 self.density, labels)
        layout.fill_risk(obs, self.positions, self._speeds, sc.side, self.density,
                         self.previous_density() if layout.risk_rate else None, sc.step_period)
        if self.team is not None and self.team.unicycle:
            obs[:, layout.slices["heading"]] = layout.headings(self.team.headings)
        return obs

    def _update_world(self, obs: np.ndarray, active: np.ndarray | None, marginal: bool) -> None:
        """:meth:`_update`'s ψ, partition, H_t and fixed observation entries in a world with
        obstacles or a static risk layer: ψ from the :class:`~tocc_env.risk.RiskField` (zero
        outside free space), the geodesic partition where obstacles bend the paths, and the
        descent points (:func:`~tocc_env.geodesic.descent_points`) as the observed centroids;
        with obstacles in one compiled call (``_refresh_world``)."""
        sc, layout = self.scenario, self.layout
        if sc.geodesic:
            risk, free = sc.risk, self._free
            act = _ALL_ACTIVE if active is None else active
            labels = np.empty(self.density.shape, dtype=np.int32)
            self._descent = np.empty((self.n, 2))
            h = sc.side / sc.resolution
            code, sums, cen, adj, pairs, gradient, self.time_cost, self.rms_response_time = \
                _refresh_world(*risk.grid_arguments(self.time), *risk.layer_arguments(),
                               self.density, self.positions, self._speeds,
                               *kernel_arguments(free), act, marginal, False, labels, h * h,
                               self._descent, obs, sc.side, self.time / sc.horizon,
                               self._prev_centroids, sc.step_period, self.dispatched,
                               layout.n_neighbors)
            self.stats = cell_stats(code, sums, cen, adj, pairs, gradient, labels, act,
                                    marginal, False)
            return
        sc.risk.grid(self.time, out=self.density)
        self.stats = partition(self.positions, self._speeds, self.density, sc.side,
                               active=active, marginal=marginal)
        st = self.stats
        self._descent = None
        self.time_cost, self.rms_response_time = _team_summary(st.cost, st.mass)
        _fill(obs, self.positions, self._speeds, sc.side, self.time / sc.horizon,
              self.observed_centroids, self._prev_centroids, sc.step_period, st.mass, st.cost,
              st.adjacency, self.dispatched, layout.n_neighbors)

    @property
    def observed_centroids(self) -> np.ndarray:
        """(N, 2) the centroids the observations hold: the range-limited cells' where ranges
        are limited, the descent points where obstacles bend the paths (the point each robot's
        ∂H_t/∂p_i points away from, the centroid where its cell is in sight), else the cells'."""
        if self.limited is not None:
            return self.limited.centroid
        return self.stats.centroid if self.stats.gradient is None else self._descent

    def _limited_observations(self, obs: np.ndarray) -> np.ndarray:
        """The observations of range-limited robots (see :mod:`tocc_env.sensing`): every entry
        from what the robot senses within ``sensing_radius`` and hears within ``comm_radius``."""
        sc = self.scenario
        self.limited = limited_cells(
            self.positions, self._speeds, self.density, sc.side, _range(sc.sensing_radius),
            _range(sc.comm_radius), self._limited_active())
        if self.steps == 0:   # no step yet: the centroids are their own previous value
            self._prev_centroids = self.limited.centroid
        return self.observations(out=obs)

    def _limited_active(self) -> np.ndarray:
        """Robots that sense, hear and are heard: those covering (alive, not dispatched)."""
        return self.alive & ~self.dispatched

    def _covering(self) -> np.ndarray | None:
        """Robots in the partition: ``None`` (all) unless some are away at accidents.

        Dispatched robots leave the partition unless ``scenario.dispatch_in_partition``; if that
        would leave too few (none, or one under the marginal reward, whose H_t without the sole
        robot is infinite), everyone stays in.
        """
        alive = None if self.team is None or self.team.schedule is None else self.team.alive
        if self.incidents is None or self.scenario.dispatch_in_partition:
            return None if alive is None or alive.all() else self._survivors(alive)
        away = self.incidents.dispatched
        alive = np.ones(self.n, dtype=bool) if alive is None else alive
        if not away.any() or int((alive & ~away).sum()) < self._needed:
            return None if alive.all() else self._survivors(alive)
        return alive & ~away

    def _survivors(self, alive: np.ndarray) -> np.ndarray:
        """The robots left to cover: the survivors, or (when none survive) those that failed
        during the last step, standing where they stopped, for the final H_t."""
        if alive.any():
            return alive
        return np.isin(np.arange(self.n), self.team.failed_now)

    @property
    def alive(self) -> np.ndarray:
        """(N,) bool: robots that have not failed (all of them without failures)."""
        return np.ones(self.n, dtype=bool) if self.team is None else self.team.alive

    @property
    def team_lost(self) -> bool:
        """Whether the episode has ended because too few robots are left: none (one under the
        marginal reward, which needs H_t without a robot)."""
        if self.team is None or self.team.schedule is None:
            return False
        return int(self.team.alive.sum()) < self._needed

    @property
    def _needed(self) -> int:
        """Robots the reward needs in the partition: 2 under the marginal reward (it takes H_t
        without a robot), else 1."""
        return 2 if self.reward == "marginal" else 1

    # ---- phase 2 -------------------------------------------------------------------------------
    def add_accident(self, position: tuple[float, float] | np.ndarray) -> Accident:
        """Inject an accident at ``position`` now; the robot sent starts flying at the next step."""
        if self.stats is None:
            raise RuntimeError("add_accident() called before reset(): call reset() first")
        manager = self.incidents or IncidentManager(self.scenario, self._incident_rng)
        manager.failed |= ~self.alive   # a manager made now has not seen the failures so far
        record = manager.add(position, self.time, self.positions)
        self.incidents = manager   # only now: a rejected position leaves phase 2 off
        return record

    @property
    def dispatched(self) -> np.ndarray:
        """(N,) bool: robots away at an accident (read-only view)."""
        return self._idle if self.incidents is None else self.incidents.dispatched

    @property
    def accident_log(self) -> list[Accident]:
        """Accidents of the episode so far, in order of occurrence."""
        return [] if self.incidents is None else self.incidents.log

    # ---- outputs -------------------------------------------------------------------------------
    def observations(self, out: np.ndarray | None = None) -> np.ndarray:
        """The (N, D) observation block of the current state (range-limited cells where the
        scenario limits the ranges)."""
        sc = self.scenario
        cells = self.stats if self.limited is None else self.limited
        return self.layout.build(
            positions=self.positions, speeds=self._speeds, side=sc.side, horizon=sc.horizon,
            time=self.time, centroids=self.observed_centroids,
            prev_centroids=self._prev_centroids,
            period=sc.step_period, mass=cells.mass, cost=cells.cost,
            adjacency=cells.adjacency, dispatched=self.dispatched, density=self.density,
            labels=self.stats.labels, out=out,
            limited=None if self.limited is None else (self.limited, sc.sensing_radius,
                                                       sc.comm_radius, self._limited_active()),
            headings=None if self.team is None else self.team.headings,
            previous_density=self.previous_density() if self.layout.risk_rate else None)

    def previous_density(self) -> np.ndarray:
        """ψ one env step ago (the ``risk_rate`` entry's earlier look): the scenario's field is
        a function of time, so it is computed again rather than kept; before the first step
        ψ now."""
        if self.steps == 0:
            return self.density
        return self.scenario.risk.grid(self.time - self.scenario.step_period)

    def rewards(self) -> np.ndarray:
        return reward_values(self.reward, self.reward_scale, self.time_cost, self.stats.cost,
                             self.stats.marginal)

    def robot_infos(self) -> list[dict[str, Any]]:
        """Per robot: its cell's ``mass``, ``centroid``, ``cost``; the team's ``time_cost`` and
        ``rms_response_time``; ``dispatched``, ``accident_id`` (the index in :attr:`accident_log`
        of the accident it answers, −1 while it covers) and ``accidents_reached`` (how many
        accidents robots reached during the last step). Numbers and fixed-shape arrays only, the
        same keys at every step, so that clients which turn infos into arrays (TorchRL) can.
        Built in one pass: it runs at every env step."""
        st = self.stats
        mass, cost = st.mass.tolist(), st.cost.tolist()
        centroids = st.centroid.copy()
        dispatched = self.dispatched.tolist()
        ids = self.accident_ids().tolist()
        reached = len(self.resolved)
        out = [{"mass": mass[i], "centroid": centroids[i], "cost": cost[i],
                "time_cost": self.time_cost, "rms_response_time": self.rms_response_time,
                "dispatched": dispatched[i], "accident_id": ids[i],
                "accidents_reached": reached} for i in range(self.n)]
        extra = self.robot_extras()
        if extra:
            failed = extra.pop("failed", None)
            for i, info in enumerate(out):
                info.update(extra)
                if failed is not None:
                    info["failed"] = bool(failed[i])
        return out

    def robot_extras(self) -> dict[str, Any]:
        """The infos of real robots, present only where the scenario has them: ``collisions``
        (pairs of robots closer than the sum of their radii now) and ``min_separation`` (the
        least ‖p_i − p_j‖ − 2r, m, capped at the side) with ``robot_radius`` > 0; ``failed``
        (N,) bool with failures."""
        sc = self.scenario
        extra: dict[str, Any] = {}
        if sc.robot_radius > 0:
            extra["collisions"], extra["min_separation"] = self.separation()
        if sc.may_fail:
            extra["failed"] = ~self.alive
        return extra

    def separation(self) -> tuple[int, float]:
        """(pairs closer than the sum of radii, least clearance ‖p_i − p_j‖ − 2r in m, capped at
        the side)."""
        return team_separation(self.positions, self.scenario)

    @property
    def failed_now(self) -> list[int]:
        """Robots that failed during the last step."""
        return [] if self.team is None else self.team.failed_now

    def accident_ids(self) -> np.ndarray:
        """(N,) int64: per robot, the index in :attr:`accident_log` of the accident it answers,
        −1 while it covers."""
        return (np.full(self.n, -1, dtype=np.int64) if self.incidents is None
                else self.incidents.assignments())

    def frame(self, size: int = 512) -> np.ndarray:
        """An RGB picture of the current state (risk field, cells, robots, objects)."""
        from tocc_env.rendering import render_frame
        sc, st = self.scenario, self.stats
        return render_frame(self.density, st.labels, self.positions, self._speeds, sc.side,
                            objects=sc.risk.centers(self.time), centroids=st.centroid,
                            dispatched=self.dispatched,
                            accidents=None if self.incidents is None else self.incidents.open_sites(),
                            size=size, **self._robot_marks(), **self._world_marks())

    def _robot_marks(self) -> dict[str, Any]:
        """What :func:`~tocc_env.rendering.render_frame` draws of real robots: failed ones,
        headings, bodies, sensing ranges and the pairs in collision (only what the scenario has)."""
        sc = self.scenario
        marks: dict[str, Any] = {}
        if sc.may_fail:
            marks["failed"] = ~self.alive
        if self.team is not None and self.team.unicycle:
            marks["headings"] = self.team.headings
        if sc.sensing_radius is not None:
            marks["ranges"] = sc.sensing_radius
        if sc.robot_radius > 0:
            marks["radius"] = sc.robot_radius
            gap = self.positions[:, None, :] - self.positions[None, :, :]
            close = np.hypot(gap[..., 0], gap[..., 1]) < 2 * sc.robot_radius
            marks["collisions"] = np.argwhere(np.triu(close, 1))
        return marks

    def _world_marks(self) -> dict[str, Any]:
        """What :func:`~tocc_env.rendering.render_frame` draws of the world's walls: the
        obstacles and the area, where the scenario has them."""
        sc = self.scenario
        return {"obstacles": sc.obstacles, "area": sc.area} if sc.geodesic else {}

    def state(self) -> np.ndarray:
        """Global state for centralized critics: see :meth:`state_size`."""
        sc, st = self.scenario, self.stats
        return team_state(self.positions, self._speeds, st.centroid, st.mass, self.dispatched,
                          np.asarray(self.time / sc.horizon), sc.side)

    def state_size(self) -> int:
        """positions (2N) + speed ratios (N) + centroid offsets (2N) + mass shares (N) +
        dispatched flags (N) + elapsed fraction (1)."""
        return 7 * self.n + 1


def _range(radius: float | None) -> float:
    return math.inf if radius is None else radius


def configure(scenario: Scenario | RandomizedFamily, reward: str, reward_scale: float,
              n_neighbors: int, risk_patch: int, risk_map: int = 0, risk_rate: bool = False
              ) -> tuple[RandomizedFamily | None, Scenario, float, ObservationLayout]:
    """Check a sim's options: (the family or ``None``, the first world, the reward scale, the
    observation layout)."""
    if not isinstance(scenario, (Scenario, RandomizedFamily)):
        raise TypeError(f"scenario must be a Scenario, a RandomizedFamily or a preset name, "
                        f"got {scenario!r}")
    if reward not in REWARDS:
        raise ValueError(f"unknown reward {reward!r}; allowed: {list(REWARDS)}")
    family = scenario if isinstance(scenario, RandomizedFamily) else None
    first = family.sample(np.random.default_rng(0)) if family else scenario
    if reward == "marginal" and first.n_robots < 2:
        raise ValueError("reward='marginal' needs at least 2 robots (it is H_t without the "
                         "robot minus H_t)")
    if risk_map and first.range_limited:
        raise ValueError("risk_map is not available to range-limited robots yet (scenario "
                         "fields sensing_radius / comm_radius): use risk_map=0")
    return (family, first, positive_float(reward_scale, "reward_scale"),
            ObservationLayout(n_neighbors=n_neighbors, patch=risk_patch,
                              heading=first.dynamics == "unicycle", risk_map=risk_map,
                              risk_rate=risk_rate))


def draw_world(spec: Scenario | RandomizedFamily, rng: np.random.Generator,
               positions: np.ndarray | None = None) -> tuple[Scenario, np.ndarray]:
    """The scenario and (N, 2) start positions of a new episode.

    Draws in a fixed order — the family's world, then uniform starts unless ``positions`` or the
    scenario's ``initial_positions`` give them (robots with a body start apart, see
    :func:`apart`) — so every sim seeded alike starts alike.
    """
    sc = spec.sample(rng) if isinstance(spec, RandomizedFamily) else spec
    if positions is not None:
        return sc, np.array(positions, dtype=float)
    if sc.initial_positions is None:
        if sc.robot_radius > 0 or sc.geodesic:
            return sc, apart(sc, rng)
        return sc, rng.uniform(0.0, sc.side, size=(sc.n_robots, 2))
    return sc, np.array(sc.initial_positions, dtype=float)


def apart(scenario: Scenario, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) uniform start positions in free space, no two robots closer than their bodies
    allow: 2·robot_radius, plus four lookaheads for unicycles (so that the points a safety filter
    keeps apart start apart too), and with a body, at least its radius from every wall. Each
    robot is drawn again until it stands free and clears the ones before it."""
    sc = scenario
    gap = 2 * sc.robot_radius + (4 * DEFAULT_LOOKAHEAD if sc.dynamics == "unicycle" else 0.0)
    room = sc.free_space.shape.buffer(-sc.robot_radius) if sc.geodesic else None
    out = np.empty((sc.n_robots, 2))
    for i in range(sc.n_robots):
        for _ in range(10_000):
            p = rng.uniform(0.0, sc.side, size=2)
            if room is not None and not shapely.intersects_xy(room, p[0], p[1]):
                continue
            if i == 0 or np.hypot(*(out[:i] - p).T).min() >= gap:
                break
        else:
            raise ValueError(f"could not place {sc.n_robots} robots of radius {sc.robot_radius} m "
                             f"apart in the free space of a {sc.side} m square: fewer or smaller "
                             f"robots")
        out[i] = p
    return out


def team_separation(positions: np.ndarray, scenario: Scenario) -> tuple[int, float]:
    """(pairs closer than 2·``robot_radius``, least clearance ‖p_i − p_j‖ − 2r in m, capped at
    the side) of one team's (N, 2) positions."""
    radii = np.full(len(positions), scenario.robot_radius)
    return separation(positions, radii, cap=scenario.side)


def coverage_summary(cost: np.ndarray, mass: np.ndarray
                     ) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """``H_t`` and ``sqrt(H_t / M)`` (0 where M = 0) over the last (robot) axis: floats for one
    team, cost and mass (N,); (B,) arrays for B teams, (B, N).

    sqrt(H_t / M) is the RMS time for the first robot to reach an accident drawn from ψ. The
    sums run as in a :class:`CoverageSim` step, so a batch of teams gets the same bits.
    """
    if cost.ndim == 1:
        return _team_summary(cost, mass)
    time_cost = np.empty(cost.shape[0])
    rms = np.empty(cost.shape[0])
    _summaries(cost, mass, time_cost, rms)
    return time_cost, rms


def team_state(positions: np.ndarray, speeds: np.ndarray, centroid: np.ndarray, mass: np.ndarray,
               dispatched: np.ndarray, elapsed: np.ndarray, side: float) -> np.ndarray:
    """:meth:`CoverageSim.state` (float32) of one team, positions (N, 2) and elapsed fraction
    ``()``, or of B teams, (B, N, 2) and (B,) -> (B, 7N + 1); the same bits either way."""
    lead = positions.shape[:-2]
    total = mass.sum(axis=-1, keepdims=True)
    shares = np.divide(mass, total, out=np.zeros_like(mass), where=total > 0)
    return np.concatenate([
        (positions / side).reshape(*lead, -1), speeds / speeds.max(axis=-1, keepdims=True),
        ((centroid - positions) / side).reshape(*lead, -1), shares,
        dispatched.astype(float), elapsed[..., None],
    ], axis=-1).astype(np.float32)


def reward_values(reward: str, scale: float, time_cost: float | np.ndarray, cost: np.ndarray,
                  marginal: np.ndarray | None) -> np.ndarray:
    """Per-robot rewards, shaped like ``cost``: (N,) for one team, (B, N) for B teams."""
    if reward == "team":
        if cost.ndim == 1:   # one team: fill is several times cheaper than broadcasting
            out = np.empty(cost.shape)
            out.fill(-float(time_cost) / scale)
            return out
        return np.zeros_like(cost) + (-np.asarray(time_cost) / scale)[..., None]
    if reward == "marginal":
        return marginal / scale
    return -cost / scale

"""A centralized, privileged planner: choose the basin of H_t to settle in, not just descend."""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import numba
import numpy as np
from scipy.optimize import linear_sum_assignment

from baselines._local import LocalController
from tocc_env.geodesic import descent_points, geodesic_partition
from tocc_env.observation import ObservationLayout
from tocc_env.partition import lloyd_batch, partition_batch
from tocc_env.risk import RiskField
from tocc_env.scenario import Scenario


class PlannerController(LocalController):
    """Receding-horizon choice among local optima of H_t, with the transit cost counted.

    ## Description
    Every local policy (Lloyd, fixed-time, greedy) settles in the local optimum of H_t nearest
    its start; better optima are 4–11 % lower on the paper's scenario. This planner looks for
    them. Every ``replan_period`` seconds it builds candidate *plans* — a target point per robot,
    flown to at top speed, after which the robot tracks its centroid greedily — and scores each
    by simulating the team under it over the next ``window`` seconds (or up to the horizon,
    whichever is sooner) on a coarse grid of the
    *known future* density (the scenario's object paths are deterministic):

    - keep going greedily (no targets);
    - keep the current plan (the targets not reached yet);
    - for each of the ``lookaheads`` (seconds ahead of now), ``restarts`` local optima of the
      density then, each found by the generalized Lloyd map p ← C(p) from random positions, as
      they are and reassigned to the robots by least squared travel time (robots differ in
      speed, so who goes where matters) and refined by Lloyd again from that assignment. A basin
      that is good now may not last as the objects move: the later lookahead finds the ones
      worth flying to.

    The score is the mean H_t over the window, transit included. A new plan is adopted only if
    it beats the better of "greedy" and "current plan" by ``margin`` (relative), so noise in the
    model does not make the team zig-zag between basins. Robots move at ‖u_i‖ ≤ v_i always.

    ## Privileged
    It reads the full density ψ(·, t') of the scenario at present and future times t' (a real
    team would need a forecast of the objects' motion; with ``known_future=False`` only the
    present one), and the whole team's positions. Its
    registered name is ``"planner"``; tables mark it as privileged. Learned agents never read
    what it reads.

    ## Arguments
    - ``scenario``: the world, including its objects' paths (read for the future density).
    - ``replan_period``: s between plans (2 s).
    - ``restarts``: random-restart local optima per plan and lookahead (10).
    - ``window``: s of the simulated future a plan is scored over (16 s).
    - ``lookaheads``: s ahead of now whose densities the restart optima are computed for
      ((2, 8) s).
    - ``model_dt``: s, the step of the simulated future (0.25 s).
    - ``model_resolution``: cells per side of the planning grid (50).
    - ``margin``: relative improvement a new plan needs (0.01).
    - ``radius``: m, greedy's slow-down radius (as :class:`~baselines.GreedyCentroidController`),
      also the distance at which a robot has reached its target.
    - ``lloyd_iterations``: iterations of the generalized Lloyd map from each random start
      (40; half as many to refine a reassigned optimum).
    - ``seed``: of the restarts' random starts (reset at every episode: deterministic).
    - ``known_future``: score plans and relocations on the known future density (True), or on
      the present one frozen over the window, restarts included (False: no forecast, still the
      full present density; what an agent that sees only the present could aim for).
    - ``layout``: the env's observation layout.

    ## Obstacles
    Where obstacles or a non-convex area bend the paths, the model is geodesic too: its cells
    are the geodesic partition of a coarse free space, its Lloyd map and its greedy tracking
    follow the descent points (:func:`~tocc_env.geodesic.descent_points`), moves slide along
    walls, restarts start in free space, the assignment weighs free-space path lengths, and a
    robot flies to its target corner by corner along the shortest free path.

    ## Observations used
    Own position, top speed, centroid offset, elapsed time and dispatched flag of every robot,
    plus the scenario's density field and its future (privileged).
    """

    privileged = True

    def __init__(self, scenario: Scenario, *, replan_period: float = 2.0, restarts: int = 10,
                 window: float = 16.0, lookaheads: tuple[float, ...] = (2.0, 8.0),
                 model_dt: float = 0.25,
                 model_resolution: int = 50, margin: float = 0.01, radius: float = 1.0,
                 lloyd_iterations: int = 40, seed: int = 0, known_future: bool = True,
                 layout: ObservationLayout | None = None):
        for label, value in (("replan_period", replan_period), ("window", window),
                             ("model_dt", model_dt), ("radius", radius)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be a positive number, got {value!r}")
        for label, value in [("margin", margin)] + [("lookaheads", a) for a in lookaheads]:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{label} must be a number ≥ 0, got {value!r}")
        for label, value, low in (("restarts", restarts, 0), ("model_resolution", model_resolution, 4),
                                  ("lloyd_iterations", lloyd_iterations, 1)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{label} must be an integer ≥ {low}, got {value!r}")
        if scenario.may_fail:
            raise ValueError("the planner plans for the whole team and does not re-plan around "
                             "failed robots yet: run it on a scenario without failures or "
                             "failure_rate")
        super().__init__(scenario, name="planner", saturate=True, layout=layout)
        self.replan_period = float(replan_period)
        self.restarts = restarts
        self.window = float(window)
        self.lookaheads = tuple(float(a) for a in lookaheads)
        self.model_dt = float(model_dt)
        self.margin = float(margin)
        self.radius = float(radius)
        self.lloyd_iterations = lloyd_iterations
        self.seed = seed
        if not isinstance(known_future, bool):
            raise TypeError(f"known_future must be True or False, got {known_future!r}")
        self.known_future = known_future
        self._walls = (scenario.replace(resolution=model_resolution).free_space
                       if scenario.geodesic else None)
        self._field = (scenario.replace(resolution=model_resolution).risk if scenario.geodesic
                       else RiskField(scenario.side, model_resolution, scenario.base_risk,
                                      scenario.objects))
        self._speeds = scenario.speeds_array
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._targets = np.full((self.scenario.n_robots, 2), np.nan)
        # Corners still to pass on the way to each target (obstacles only; the next is in
        # _targets, the target itself is the last).
        self._corners: list[list[np.ndarray]] = [[] for _ in range(self.scenario.n_robots)]
        self._next_plan = -math.inf

    @property
    def flying(self) -> np.ndarray:
        """(N,) bool: the robots on their way to a plan's target (the rest track greedily)."""
        return ~np.isnan(self._targets[:, 0])

    def control(self, local: dict[str, np.ndarray]) -> np.ndarray:
        p, v = local["position"], local["speed"]
        t = float(local["elapsed"][0])
        if t >= self._next_plan - 1e-9:
            with _one_thread():
                self._plan(p, t, local["dispatched"] > 0.5)
            self._next_plan = t + self.replan_period
        to_target = self._targets - p
        far = np.hypot(to_target[:, 0], to_target[:, 1])
        for i in np.flatnonzero(far <= self.radius):
            if self._corners[i]:   # a corner on the way: on to the next one
                self._targets[i] = self._corners[i].pop(0)
                to_target[i] = self._targets[i] - p[i]
        far = np.hypot(to_target[:, 0], to_target[:, 1])
        self._targets[far <= self.radius] = np.nan   # reached: track the centroid from now on
        goal = np.where(np.isnan(self._targets), local["centroid_offset"], to_target)
        reach = np.maximum(np.hypot(goal[:, 0], goal[:, 1]), self.radius)
        return goal * (v / reach)[:, None]

    def relocation_gains(self, positions: np.ndarray, t: float, offsets: np.ndarray,
                         robots: np.ndarray | None = None) -> np.ndarray:
        """(N, K) relative gain of sending robot i alone to ``positions[i] + offsets[k]``, at top
        speed and then greedily, the rest of the team tracking greedily: 1 − (mean H_t over the
        window) / (the same with no robot sent), on the model's density as plans are scored
        (the known future, or the present one with ``known_future=False``). NaN where that point is outside the area (or outside free space), and
        for the robots not in ``robots`` (indices; default all: the cost is one simulated window
        per robot and point).

        A learner's teacher (``tocc imitate --head relocation``): the team's best single
        relocation every 2 s, taken when it gains ≥ 1 %, does about as well as the plans of whole
        teams (held out, 0.958× greedy on paper starts 1000–1009 against the planner's 0.947×,
        and 0.992× as the planner's on 8 randomized worlds of 2–32 robots).
        """
        p = np.asarray(positions, dtype=float)
        offsets = np.asarray(offsets, dtype=float)
        n, k = len(p), len(offsets)
        points = p[:, None, :] + offsets[None, :, :]
        side = self.scenario.side
        inside = ((points >= 0.0) & (points <= side)).all(-1)
        if robots is not None:
            chosen = np.zeros(n, dtype=bool)
            chosen[np.asarray(robots, dtype=int)] = True
            inside &= chosen[:, None]
        if self._walls is not None:
            inside &= self.scenario.free_space.contains(points.reshape(-1, 2)).reshape(n, k)
        robot, where = np.nonzero(inside)
        plans = np.full((len(robot) + 1, n, 2), np.nan)
        plans[np.arange(1, len(robot) + 1), robot] = points[robot, where]
        with _one_thread():
            scores = self._simulate(p, plans, t)
        gains = np.full((n, k), np.nan)
        gains[robot, where] = 1.0 - scores[1:] / scores[0]
        return gains

    # ---- planning ------------------------------------------------------------------------------
    def _plan(self, p: np.ndarray, t: float, away: np.ndarray) -> None:
        n = len(p)
        candidates = [np.full((n, 2), np.nan), self._targets.copy()]
        for ahead in self.lookaheads:
            candidates += self._restart_optima(p, self._density(t + ahead, t))
        plans = np.stack(candidates)
        plans[:, away] = np.nan    # robots away at an accident are flown by the env
        scores = self._simulate(p, plans, t)
        keep = min(scores[0], scores[1])
        best = int(np.argmin(scores))
        if best >= 2 and scores[best] < keep * (1.0 - self.margin):
            self._fly(p, plans[best])
        elif scores[1] > scores[0]:
            self._targets[:] = np.nan
            self._corners = [[] for _ in self._corners]

    def _fly(self, p: np.ndarray, targets: np.ndarray) -> None:
        """Adopt ``targets``: straight there, or with obstacles along each shortest free path
        (the scenario's, at full resolution), corner by corner."""
        self._targets = targets.copy()
        if self._walls is None:
            return
        free = self.scenario.free_space
        for i, goal in enumerate(targets):
            route = _corners(free, p[i], goal)
            self._targets[i] = route.pop(0) if route else np.nan
            self._corners[i] = route

    def _density(self, at: float, now: float) -> np.ndarray:
        """The model's density at time ``at``, planning at ``now``: the known future's, or with
        ``known_future=False`` the present one."""
        return self._field.grid(at if self.known_future else now)

    def _restart_optima(self, p: np.ndarray, grid: np.ndarray) -> list[np.ndarray]:
        if self.restarts == 0:
            return []
        n, side = len(p), self.scenario.side
        starts = self._rng.uniform(0.0, side, (self.restarts, n, 2))
        if self._walls is not None:
            starts = self._free_starts(starts)
        optima = self._lloyd(starts, grid)
        # Who goes where: the assignment of robots to the optimum's sites by least squared
        # travel time, then Lloyd again, since a site's cell depends on its robot's speed.
        out = []
        w = 1.0 / (self._speeds * self._speeds)
        for sites in optima:
            d2 = self._squared_paths(p, sites) * w[:, None]
            rows, cols = linear_sum_assignment(d2)
            assigned = np.empty_like(sites)
            assigned[rows] = sites[cols]
            out.append(assigned)
        refined = self._lloyd(np.stack(out), grid, self.lloyd_iterations // 2)
        return list(optima) + list(refined)

    def _free_starts(self, starts: np.ndarray) -> np.ndarray:
        """``starts`` with every point outside free space drawn again until it is free."""
        free = self.scenario.free_space
        flat = starts.reshape(-1, 2)
        bad = ~free.contains(flat)
        while bad.any():
            flat[bad] = self._rng.uniform(0.0, self.scenario.side, (int(bad.sum()), 2))
            bad = ~free.contains(flat)
        return starts

    def _squared_paths(self, p: np.ndarray, sites: np.ndarray) -> np.ndarray:
        """(N, N) squared path lengths from each robot to each site (free-space ones with
        obstacles)."""
        if self._walls is None:
            return ((p[:, None, :] - sites[None, :, :]) ** 2).sum(-1)
        free = self.scenario.free_space
        return np.array([[free.distance(a, b) ** 2 for b in sites] for a in p])

    def _cells(self, x: np.ndarray, dens: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B,) H_t and (B, N, 2) centroids of B teams on the model grid; with obstacles the
        geodesic H_t and the descent points, which the Lloyd map and greedy tracking follow."""
        speeds = np.broadcast_to(self._speeds, x.shape[:2]).copy()
        if self._walls is None:
            st = partition_batch(x, speeds, dens, self.scenario.side)
            return st.time_cost, st.centroid
        cost, points = np.empty(len(x)), np.empty_like(x)
        for b in range(len(x)):
            st = geodesic_partition(x[b], self._speeds, dens[b], self._walls)
            cost[b] = st.time_cost
            points[b] = descent_points(st, x[b], self._speeds)
        return cost, points

    def _moved(self, x: np.ndarray, new: np.ndarray) -> np.ndarray:
        """Where the moves x → new end: there, or stopped and slid along the walls."""
        if self._walls is None:
            return new
        return self._walls.slide(x.reshape(-1, 2), new.reshape(-1, 2)).reshape(x.shape)

    def _lloyd(self, starts: np.ndarray, grid: np.ndarray, iterations: int | None = None
               ) -> np.ndarray:
        dens = np.ascontiguousarray(np.broadcast_to(grid, (len(starts), *grid.shape)))
        iterations = iterations or self.lloyd_iterations
        if self._walls is None:
            return lloyd_batch(starts, np.broadcast_to(self._speeds, starts.shape[:2]).copy(),
                               dens, self.scenario.side, iterations)
        x = starts.copy()   # with obstacles: toward the descent points, sliding along walls
        for _ in range(iterations):
            x = self._moved(x, self._cells(x, dens)[1])
        return x

    def _simulate(self, p: np.ndarray, plans: np.ndarray, t: float) -> np.ndarray:
        """Mean H_t over the window of each plan (B plans), the team flying to the targets at
        top speed and then tracking its centroids, on the coarse grid of the future density."""
        b, n = plans.shape[:2]
        # Nothing after the horizon counts: a transit that pays off only later is not worth it.
        left = min(self.window, self.scenario.horizon - t)
        steps = max(1, round(left / self.model_dt))
        dt = self.model_dt
        x = np.broadcast_to(p, (b, n, 2)).copy()
        targets, corners = self._routes(p, plans)
        step_len = (self._speeds * dt)[None, :]
        dens = np.empty((b, self._field.resolution, self._field.resolution))
        total = np.zeros(b)
        for k in range(steps):
            dens[:] = self._density(t + k * dt, t)
            cost, centroid = self._cells(x, dens)
            total += cost
            flying = ~np.isnan(targets[..., 0])
            goal = np.where(flying[..., None], targets, centroid) - x
            dist = np.hypot(goal[..., 0], goal[..., 1])
            move = np.minimum(dist, step_len)
            with np.errstate(invalid="ignore", divide="ignore"):
                x = self._moved(x, x + np.where(dist[..., None] > 0,
                                                goal * (move / dist)[..., None], 0.0))
            arrived = flying & (dist <= step_len)
            targets[arrived] = np.nan
            if corners:   # with obstacles: a corner passed, on to the next one
                for j, i in zip(*np.nonzero(arrived)):
                    if corners[j][i]:
                        targets[j, i] = corners[j][i].pop(0)
        return total / steps

    def _routes(self, p: np.ndarray, plans: np.ndarray
                ) -> tuple[np.ndarray, list[list[list[np.ndarray]]]]:
        """Each plan's first waypoints (B, N, 2) and the corners after them: the targets and
        none, or with obstacles the corners of the shortest free paths on the model's walls."""
        targets = plans.copy()
        if self._walls is None:
            return targets, []
        corners: list[list[list[np.ndarray]]] = []
        for j, plan in enumerate(plans):
            corners.append([])
            for i, goal in enumerate(plan):
                route = _corners(self._walls, p[i], goal)
                targets[j, i] = route.pop(0) if route else np.nan
                corners[j].append(route)
        return targets, corners


def _corners(free, start: np.ndarray, goal: np.ndarray) -> list[np.ndarray]:
    """The corners of the shortest free path start → goal after the start, the goal last;
    none for no goal (NaN) or one in another piece of free space (the robot stays put)."""
    if np.isnan(goal[0]):
        return []
    try:
        return list(free.shortest_path(start, goal)[1:])
    except ValueError:
        return []


@contextmanager
def _one_thread() -> Iterator[None]:
    """Plan on the calling thread alone: the batched kernel's worker threads stall by whole time
    slices on a loaded machine (a batch of 26 plans on 50² took 10 ms on two threads against
    1.3 ms on one, with the benchmark's other worker busy), and the benchmark runs a policy per
    core already. numba's thread count is per calling thread; it is restored after."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)

"""B coverage worlds stepped as one: the batched core and ``CoverageVectorEnv``.

- :class:`BatchedCoverageSim` — B worlds of one team size as arrays with a leading world axis;
  one step is a few array operations, one :func:`~tocc_env.partition.partition_batch` call and
  one compiled observation pass for all B worlds. Phase 1 only.
- :class:`CoverageSimLoop` — the same interface over B :class:`~tocc_env.simulation.CoverageSim`
  stepped one after the other: the reference the batch is tested against, and the path for what
  the batch does not do (accidents). :func:`coverage_worlds` picks one of the two.
- :class:`CoverageVectorEnv` — the Gymnasium ``vector_entry_point`` of ``tocc_env/Coverage-v0``.

Both sims share their pieces with ``CoverageSim`` (:func:`~tocc_env.simulation.draw_world`, the
dynamics, :func:`~tocc_env.simulation.coverage_summary`,
:func:`~tocc_env.simulation.reward_values`, the compiled observation fill), so a batch of B worlds
is bit-identical to B ``CoverageSim`` seeded alike.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from tocc_env._validation import as_action, check_actions, check_positions, positive_int
from tocc_env.dynamics import advance
from tocc_env.parallel_env import resolve_scenario
from tocc_env.partition import partition_batch
from tocc_env.risk import grid_batch
from tocc_env.scenario import Scenario, agent_names
from tocc_env.scenarios import RandomizedFamily
from tocc_env.simulation import (
    CoverageSim,
    configure,
    coverage_summary,
    draw_world,
    reward_values,
    team_separation,
    team_state,
)

__all__ = ["BatchedCoverageSim", "CoverageSimLoop", "CoverageVectorEnv", "coverage_worlds"]


_CHUNK_BYTES = 4 << 20   # density grids per partition_batch call, bytes


def _unbatchable(scenario: Scenario) -> str | None:
    """Why :class:`BatchedCoverageSim` cannot run ``scenario`` (``None``: it can)."""
    if scenario.accident_rate > 0:
        return ("accidents (accident_rate > 0) move robots and change the partition one world at "
                "a time")
    if scenario.dynamics != "single_integrator" or scenario.safety != "none":
        return (f"dynamics={scenario.dynamics!r} and safety={scenario.safety!r} run through each "
                f"world's RobotTeam")
    if scenario.range_limited:
        return "range-limited observations (sensing_radius, comm_radius) are built world by world"
    if scenario.geodesic or scenario.static_risk:
        return ("obstacles, a non-convex area or a static risk layer (obstacles, area, "
                "risk_zones, risk_raster) run the geodesic kernel world by world")
    return None


def _selected(mask: np.ndarray | None, count: int) -> np.ndarray:
    """Indices of the worlds ``mask`` (bool, (B,)) selects; all of them for ``None``."""
    if mask is None:
        return np.arange(count)
    m = np.asarray(mask)
    if m.dtype != np.bool_ or m.shape != (count,):
        raise ValueError(f"mask must be a bool array of shape ({count},), got dtype {m.dtype} and "
                         f"shape {m.shape}")
    return np.flatnonzero(m)


class BatchedCoverageSim:
    """B coverage worlds of one team size, stepped together.

    The state is held as arrays with a leading world axis: ``positions`` (B, N, 2), ``speeds``
    (B, N), ``time`` and ``steps`` (B,), the cell statistics ``mass``,
    ``centroid``, ``cost``, ``adjacency`` (and ``marginal`` for that reward), ``time_cost`` and
    ``rms_response_time`` (B,), and the observations ``obs`` (B, N, D) float32. One :meth:`step`
    of all worlds runs Python once, not once per world, except where the worlds' risk fields or
    disturbances differ: those are evaluated once per distinct (scenario, time), so B worlds of
    one scenario in step cost one evaluation, and a family's worlds a few lines of Python each
    (the objects' positions; their grids are then filled by one compiled call per chunk). The partition runs
    in chunks of worlds whose density grids fit a few MB (at most 52 worlds at 100²), one
    :func:`~tocc_env.partition.partition_batch` call each, so the grids are read from cache and
    B worlds of one scenario copy ψ into one chunk's worth of slots, not into B.

    Results are bit-identical to B :class:`~tocc_env.simulation.CoverageSim` reset with the same
    generators and stepped with the same actions (tests/test_vector_env.py).

    Limits (:class:`CoverageSimLoop` has none of them; :func:`coverage_worlds` picks for you):

    - phase 1 only: ``accident_rate`` must be 0 (the incident manager runs per world);
    - the worlds share the area side, grid resolution, step period, horizon and saturation, as
      every world of one :class:`~tocc_env.scenario.Scenario` or
      :class:`~tocc_env.scenarios.RandomizedFamily` does (a family varies the speeds, objects,
      risk and disturbance, never these).

    Args:
        scenario: one scenario for every world, or a family resampled per world at its reset.
        num_worlds: B.
        reward: as for ``CoverageSim``.
        reward_scale: as for ``CoverageSim``.
        n_neighbors: as for ``CoverageSim``.
        risk_patch: as for ``CoverageSim``.
    """

    live_worlds = False   # world(b) returns a snapshot

    def __init__(self, scenario: Scenario | RandomizedFamily, num_worlds: int, *,
                 reward: str = "team", reward_scale: float = 1e4, n_neighbors: int = 4,
                 risk_patch: int = 0):
        self.family, first, self.reward_scale, self.layout = configure(
            scenario, reward, reward_scale, n_neighbors, risk_patch)
        why = _unbatchable(first)
        if why:
            raise ValueError(f"BatchedCoverageSim cannot run this: {why}. CoverageSimLoop runs "
                             f"it world by world (coverage_worlds() picks it for you).")
        self.reward = reward
        self.spec = scenario
        self.scenario = first   # a template for the fields every world shares
        b = self.num_worlds = positive_int(num_worlds, "num_worlds")
        n = self.n = first.n_robots
        res = first.resolution
        self.side, self.period = first.side, first.step_period
        self.horizon, self.max_steps, self.saturate = first.horizon, first.max_steps, first.saturate
        self.scenarios: list[Scenario] = [first] * b
        self.positions = np.zeros((b, n, 2))
        self.speeds = np.tile(first.speeds_array, (b, 1))
        self.velocity = np.zeros((b, n, 2))
        self.steps = np.zeros(b, dtype=np.int64)
        self.time = np.zeros(b)
        # ψ for at most one chunk of worlds at a time: a few MB that stay in cache between
        # being written and being read by the kernel (all B grids would be 80 KB each at 100²).
        self._chunk = min(b, max(1, _CHUNK_BYTES // (8 * res * res)))
        self._densities = np.empty((self._chunk, res, res))
        # (t, k): the first k slots hold ψ(t) of the one scenario (None: anything else).
        self._held: tuple[float, int] | None = None
        self.mass = np.zeros((b, n))
        self.centroid = np.zeros((b, n, 2))
        self.prev_centroids = np.zeros((b, n, 2))
        self.cost = np.zeros((b, n))
        self.adjacency = np.zeros((b, n, n), dtype=bool)
        self.marginal = np.zeros((b, n)) if reward == "marginal" else None
        self.time_cost = np.zeros(b)
        self.rms_response_time = np.zeros(b)
        self.obs = np.zeros((b, n, self.layout.size), dtype=np.float32)
        # The risk patch is cut out chunk by chunk, while the chunk's ψ is in the buffer.
        self._patches = np.zeros((b, n, risk_patch * risk_patch), dtype=np.float32)
        self.dispatched = np.zeros((b, n), dtype=bool)
        self.dispatched.flags.writeable = False
        # Phase 1 only: no robot answers an accident, none is reached.
        self.accident_ids = np.full((b, n), -1, dtype=np.int64)
        self.accident_ids.flags.writeable = False
        self.accidents_reached = np.zeros(b, dtype=np.int64)
        self.accidents_reached.flags.writeable = False
        self._all = np.arange(b)
        self._started = np.zeros(b, dtype=bool)

    # ---- state transitions ---------------------------------------------------------------------
    def reset(self, rngs: Sequence[np.random.Generator], mask: np.ndarray | None = None,
              positions: np.ndarray | None = None) -> np.ndarray:
        """Start a new episode in every world, or in those ``mask`` (bool (B,)) selects.

        World b draws from ``rngs[b]`` exactly as ``CoverageSim.reset(rngs[b])`` does;
        ``positions`` (B, N, 2) gives the start positions instead. Returns ``obs``.
        """
        idx = _selected(mask, self.num_worlds)
        for b in idx:
            sc, start = draw_world(self.spec, rngs[b], None if positions is None else positions[b])
            self.scenarios[b] = sc
            self.positions[b] = start
            self.speeds[b] = sc.speeds_array
        self.steps[idx] = 0
        self.time[idx] = 0.0
        self._update_partition(idx)
        self.prev_centroids[idx] = self.centroid[idx]
        self._started[idx] = True
        return self._observe()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance every world one env step under ``actions`` (B, N, 2), fractions of top speed.

        Returns ``obs`` (B, N, D) (the sim's own buffer: copy what must outlive the next call),
        the rewards (B, N) and which worlds are at their horizon (B,); a world there keeps
        stepping past it until it is reset.
        """
        if not self._started.all():
            raise RuntimeError(f"step() before reset(): worlds "
                               f"{np.flatnonzero(~self._started).tolist()} were never reset")
        if np.shape(actions) != self.positions.shape:
            raise ValueError(f"actions must have shape {self.positions.shape} (worlds, robots, "
                             f"2), got {np.shape(actions)}")
        self.velocity, self.positions = advance(actions, self.speeds, self.saturate,
                                                self.positions, self.period, self._drift(),
                                                self.side)
        self.steps += 1
        # Whole steps times the period, as CoverageSim: t stays exact over long episodes.
        self.time = self.steps * self.period
        # The old centroids become the previous ones; the new go into the other buffer.
        self.prev_centroids, self.centroid = self.centroid, self.prev_centroids
        self._update_partition(self._all)
        return self._observe(), self.rewards(), self.steps >= self.max_steps

    def _drift(self) -> np.ndarray:
        """(B, 1, 2): each world's ∫d over the coming step; worlds of one scenario at one time
        share it."""
        drift = np.empty((self.num_worlds, 1, 2))
        if self.family is not None:
            for b, sc in enumerate(self.scenarios):
                drift[b] = sc.disturbance_displacement(float(self.time[b]), self.period)
            return drift
        t = self.time[0]
        if (self.time == t).all():   # unless some worlds were reset apart
            drift[:] = self.scenario.disturbance_displacement(float(t), self.period)
            return drift
        for t in np.unique(self.time):
            drift[self.time == t] = self.scenario.disturbance_displacement(float(t), self.period)
        return drift

    def _update_partition(self, idx: np.ndarray) -> None:
        whole = idx.size == self.num_worlds
        # Chunks of equal size (± 1), so both cores get equal work in each call.
        chunks = [idx] if idx.size <= self._chunk else np.array_split(idx, -(-idx.size //
                                                                           self._chunk))
        for worlds in chunks:
            # Views, not gathered copies, when the whole batch is updated.
            sel = slice(worlds[0], worlds[-1] + 1) if whole else worlds
            densities = self._densities_of(worlds)
            patch = self.layout.patch > 0
            st = partition_batch(self.positions[sel], self.speeds[sel], densities, self.side,
                                 marginal=self.marginal is not None, labels=patch)
            if patch:
                self._patches[sel] = self.layout.patches(self.positions[sel], self.side,
                                                         densities, st.labels)
            self.mass[sel], self.centroid[sel], self.cost[sel] = st.mass, st.centroid, st.cost
            self.adjacency[sel] = st.adjacency
            if st.marginal is not None:
                self.marginal[sel] = st.marginal
        self.time_cost, self.rms_response_time = coverage_summary(self.cost, self.mass)

    def _densities_of(self, worlds: np.ndarray) -> np.ndarray:
        """ψ of each of ``worlds`` (at most one chunk), in the reused (k, n, n) buffer.

        Worlds of one scenario at one time share a grid: it is evaluated once and copied, and not
        even copied again when the buffer already holds it (the next chunk of a batch in step).
        """
        k = worlds.size
        out = self._densities[:k]
        if self.family is not None:
            self._held = None
            return grid_batch([self.scenarios[b].risk for b in worlds], self.time[worlds], out)
        times = self.time[worlds]
        t = times[0]
        if (times == t).all():
            if self._held is None or self._held[0] != t or self._held[1] < k:
                self.scenario.risk.grid(float(t), out=out[0])
                out[1:] = out[0]
                self._held = (t, k)
            return out
        self._held = None
        for t in np.unique(times):
            slots = np.flatnonzero(times == t)
            self.scenario.risk.grid(float(t), out=out[slots[0]])
            out[slots[1:]] = out[slots[0]]
        return out

    # ---- outputs -------------------------------------------------------------------------------
    def _observe(self) -> np.ndarray:
        return self.layout.build_batch(
            positions=self.positions, speeds=self.speeds, side=self.side, horizon=self.horizon,
            time=self.time, centroids=self.centroid, prev_centroids=self.prev_centroids,
            period=self.period, mass=self.mass, cost=self.cost, adjacency=self.adjacency,
            dispatched=self.dispatched, patches=self._patches, out=self.obs)

    def rewards(self) -> np.ndarray:
        """(B, N) rewards of the current state (``reward``, divided by ``reward_scale``)."""
        return reward_values(self.reward, self.reward_scale, self.time_cost, self.cost,
                             self.marginal)

    def state(self) -> np.ndarray:
        """(B, S) float32: each world's ``CoverageSim.state()``, computed for all at once."""
        return team_state(self.positions, self.speeds, self.centroid, self.mass, self.dispatched,
                          self.time / self.horizon, self.side)

    def world(self, b: int) -> CoverageSim:
        """World ``b`` as a :class:`~tocc_env.simulation.CoverageSim` in the same state.

        A copy, for reading (``frame()``, ``state()``, ``robot_infos()``, ``stats.labels``):
        changing it leaves the batch as it was. Before the world's first reset, a sim that was
        never reset either.
        """
        sim = CoverageSim(self.scenarios[b], reward=self.reward, reward_scale=self.reward_scale,
                          n_neighbors=self.layout.n_neighbors, risk_patch=self.layout.patch)
        if self._started[b]:
            sim.restore(self.positions[b], int(self.steps[b]), self.prev_centroids[b],
                        self.velocity[b])
        return sim


class CoverageSimLoop:
    """:class:`BatchedCoverageSim`'s interface over B ``CoverageSim`` stepped one after another.

    Runs everything ``CoverageSim`` runs (accidents, the risk patch), at Python's cost per world.
    ``sims[b]`` is world b itself, so :meth:`world` returns it live, not a copy.
    """

    live_worlds = True

    def __init__(self, scenario: Scenario | RandomizedFamily, num_worlds: int, *,
                 reward: str = "team", reward_scale: float = 1e4, n_neighbors: int = 4,
                 risk_patch: int = 0):
        count = positive_int(num_worlds, "num_worlds")
        self.sims = [CoverageSim(scenario, reward=reward, reward_scale=reward_scale,
                                 n_neighbors=n_neighbors, risk_patch=risk_patch)
                     for _ in range(count)]
        first = self.sims[0]
        self.num_worlds, self.n, self.layout, self.reward = count, first.n, first.layout, reward
        self.scenario = first.scenario
        self.obs = np.zeros((count, self.n, self.layout.size), dtype=np.float32)

    def reset(self, rngs: Sequence[np.random.Generator], mask: np.ndarray | None = None,
              positions: np.ndarray | None = None) -> np.ndarray:
        for b in _selected(mask, self.num_worlds):
            self.obs[b] = self.sims[b].reset(rngs[b], None if positions is None else positions[b])
        return self.obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        never = [b for b, sim in enumerate(self.sims) if sim.stats is None]
        if never:
            raise RuntimeError(f"step() before reset(): worlds {never} were never reset")
        rewards = np.empty((self.num_worlds, self.n))
        truncated = np.empty(self.num_worlds, dtype=bool)
        for b, sim in enumerate(self.sims):
            self.obs[b], rewards[b], truncated[b] = sim.step(actions[b])
        return self.obs, rewards, truncated

    def state(self) -> np.ndarray:
        return np.stack([sim.state() for sim in self.sims])

    def world(self, b: int) -> CoverageSim:
        return self.sims[b]

    @property
    def scenarios(self) -> list[Scenario]:
        return [sim.scenario for sim in self.sims]

    @property
    def time_cost(self) -> np.ndarray:
        return np.array([sim.time_cost for sim in self.sims])

    @property
    def rms_response_time(self) -> np.ndarray:
        return np.array([sim.rms_response_time for sim in self.sims])

    @property
    def mass(self) -> np.ndarray:
        return np.stack([sim.stats.mass for sim in self.sims])

    @property
    def centroid(self) -> np.ndarray:
        return np.stack([sim.stats.centroid for sim in self.sims])

    @property
    def positions(self) -> np.ndarray:
        """(B, N, 2) every world's robot positions, m."""
        return np.stack([sim.positions for sim in self.sims])

    @property
    def cost(self) -> np.ndarray:
        return np.stack([sim.stats.cost for sim in self.sims])

    @property
    def dispatched(self) -> np.ndarray:
        return np.stack([sim.dispatched for sim in self.sims])

    @property
    def accident_ids(self) -> np.ndarray:
        return np.stack([sim.accident_ids() for sim in self.sims])

    @property
    def accidents_reached(self) -> np.ndarray:
        return np.array([len(sim.resolved) for sim in self.sims], dtype=np.int64)


Worlds = BatchedCoverageSim | CoverageSimLoop


def coverage_worlds(scenario: Scenario | RandomizedFamily, num_worlds: int, *,
                    reward: str = "team", reward_scale: float = 1e4, n_neighbors: int = 4,
                    risk_patch: int = 0) -> Worlds:
    """B worlds: a :class:`BatchedCoverageSim` where it applies, else a :class:`CoverageSimLoop`.

    One world always runs on the loop: a single ``CoverageSim`` step has less fixed cost than the
    batch's array bookkeeping (measured in ``benchmarks/bench_scale.py``), with the same results.
    """
    first = (scenario.sample(np.random.default_rng(0)) if isinstance(scenario, RandomizedFamily)
             else scenario)
    if isinstance(first, Scenario) and first.may_fail:
        raise ValueError("batched worlds keep a fixed team for the whole episode, but this "
                         "scenario has failures (failures or failure_rate > 0), which end robots' "
                         "episodes early: run it on tocc_env.parallel_env (robots leave env.agents) "
                         "or the Gymnasium CoverageEnv (it terminates when the team is lost)")
    per_world = isinstance(first, Scenario) and (num_worlds == 1
                                                 or _unbatchable(first) is not None)
    cls = CoverageSimLoop if per_world else BatchedCoverageSim
    return cls(scenario, num_worlds, reward=reward, reward_scale=reward_scale,
               n_neighbors=n_neighbors, risk_patch=risk_patch)


class CoverageVectorEnv(VectorEnv):
    """``tocc_env/Coverage-v0`` for B envs at once, batched natively.

    ## Description
    B independent copies of :class:`~tocc_env.gym_env.CoverageEnv` (one centralized controller
    per robot team) held by one :class:`BatchedCoverageSim`, so a step of all B envs costs one
    partition call, not B Python env steps. Scenarios with accidents run on
    :class:`CoverageSimLoop` instead, with the same API. This is what
    ``gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=B)`` returns (``vectorization_mode=
    "vector_entry_point"``, the default for this id); it is bit-identical to
    ``vectorization_mode="sync"`` (a ``SyncVectorEnv`` of ``CoverageEnv``) under the same seeds,
    actions and autoreset mode.

    ## Action Space
    ``Box(-1, 1, (B, N, 2), float32)``; ``single_action_space`` is ``CoverageEnv``'s (N, 2).
    Unbounded with the scenario field ``saturate=False``. NaN, inf or values outside the box
    raise ``ValueError`` naming the env and robot (``"env 3 robot_1"``); the action of an env
    being auto-reset is ignored, as ``SyncVectorEnv`` ignores it.

    ## Observation Space
    ``Box(-inf, inf, (B, N, D), float32)``: ``CoverageEnv``'s (N, D) block per env.

    ## Rewards
    (B,) float64: −H_t / ``reward_scale`` of each env.

    ## Starting State
    As ``CoverageEnv``, per env. ``reset(seed=s)`` seeds env b with ``s + b`` (a list gives one
    seed per env, ``None`` entries keep an env's generator); ``options={"positions": P}`` with P
    of shape (N, 2) for every env or (B, N, 2); ``options={"reset_mask": m}`` (bool, (B,)) resets
    only the envs where m is True.

    ## Episode End and Autoreset
    Every env is truncated at the horizon; nothing terminates. ``autoreset_mode`` (also in
    ``metadata["autoreset_mode"]``):

    - ``NEXT_STEP`` (default): the step after an env's truncation resets it, ignoring its action,
      and returns its first observation with reward 0 and ``truncated`` False;
    - ``SAME_STEP``: the truncating step resets the env and returns the new first observation;
      the last one is ``infos["final_obs"][b]`` and its infos are in ``infos["final_info"]``;
    - ``DISABLED``: reset ended envs yourself (``reset_mask``); stepping one raises.

    ## Info
    Gymnasium's vector form, an array over envs plus a mask ``"_key"`` per key: ``time_cost``
    (B,), ``rms_response_time`` (B,), ``mass`` (B, N), ``centroid`` (B, N, 2), ``cost`` (B, N),
    ``dispatched`` (B, N), ``accident_id`` (B, N) int64 (the index in env b's accident log of the
    accident each robot answers, ``env.sim.world(b).accident_log``; −1 while it covers) and
    ``accidents_reached`` (B,) int64 (how many accidents robots reached in the step), and with a
    ``robot_radius`` > 0 ``collisions`` (B,) int64 and ``min_separation`` (B,) (as the
    ParallelEnv's): numbers and fixed-shape arrays only.

    ## Arguments
    ``gymnasium.make_vec("tocc_env/Coverage-v0", num_envs=B, scenario="paper",
    render_mode=None, autoreset_mode=AutoresetMode.NEXT_STEP, reward_scale=1e4, n_neighbors=4,
    risk_patch=0, **overrides)`` or ``CoverageVectorEnv(B, ...)``; ``overrides`` are scenario
    fields. ``render_mode="rgb_array"`` makes ``render()`` return a tuple of B frames.

    ## Version History
    - v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, scenario: str | Scenario | RandomizedFamily = "paper",
                 render_mode: str | None = None, *,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 reward_scale: float = 1e4, n_neighbors: int = 4, risk_patch: int = 0,
                 **overrides: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: "
                             f"{self.metadata['render_modes']} or None")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"unknown autoreset_mode {autoreset_mode!r}; allowed: "
                             f"{[m.value for m in AutoresetMode]}") from None
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.num_envs = positive_int(num_envs, "num_envs")
        self.render_mode = render_mode
        self.sim = coverage_worlds(resolve_scenario(scenario, overrides), self.num_envs,
                                   reward="team", reward_scale=reward_scale,
                                   n_neighbors=n_neighbors, risk_patch=risk_patch)
        n, d = self.sim.n, self.sim.layout.size
        self._bound = 1.0 if self.sim.scenario.saturate else np.inf
        self.single_action_space = spaces.Box(-self._bound, self._bound, (n, 2), np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (n, d), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._names = agent_names(n)
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._ended = np.zeros(self.num_envs, dtype=bool)   # truncated, not yet reset
        self._started = False

    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Each env's generator (as ``SyncVectorEnv.np_random``)."""
        return tuple(self._rngs)

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        count = self.num_envs
        if seed is None:
            seeds: Sequence[int | None] = [None] * count
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + b for b in range(count)]
        else:
            seeds = list(seed)
            if len(seeds) != count:
                raise ValueError(f"seed as a list needs one entry per env ({count}), got "
                                 f"{len(seeds)}")
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        idx = _selected(mask, count)
        if idx.size == 0:
            raise ValueError("options['reset_mask'] selects no env: mark at least one True")
        positions = self._start_positions(opts.pop("positions", None))
        if opts:
            warnings.warn(f"ignoring unknown reset options {sorted(opts)}; supported: "
                          f"['positions', 'reset_mask']", stacklevel=2)
        # Every new generator first: a bad seed must leave every env's generator as it was.
        fresh = {b: seeding.np_random(seeds[b])[0] for b in idx if seeds[b] is not None}
        for b, rng in fresh.items():
            self._rngs[b] = rng
        self.sim.reset(self._rngs, mask, positions)
        self._ended[idx] = False
        self._started = True
        reset = np.zeros(count, dtype=bool)
        reset[idx] = True
        return self.sim.obs.copy(), self._infos(reset)

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("step() called before reset(): call envs.reset() first")
        count, mode, ended = self.num_envs, self.metadata["autoreset_mode"], self._ended
        a = as_action(actions, f"the {count} envs", (count, self.sim.n, 2))
        if ended.any():
            if mode is AutoresetMode.DISABLED:
                raise RuntimeError(f"envs {np.flatnonzero(ended).tolist()} reached the horizon: "
                                   f"reset them (options={{'reset_mask': ...}}) before stepping "
                                   f"(autoreset_mode=DISABLED)")
            a = a.copy()
            a[ended] = 0.0
        check_actions(a, self._names, self._bound)
        if ended.all():   # every env starts over: no step to take
            rewards = np.zeros(count)
            truncated = np.zeros(count, dtype=bool)
        else:
            _, team, truncated = self.sim.step(a)
            rewards = team[:, 0].copy()   # the team reward: every robot's entry is the same
        infos: dict[str, Any] = {}
        if ended.any():
            self.sim.reset(self._rngs, ended)
            rewards[ended] = 0.0
            truncated[ended] = False
        elif mode is AutoresetMode.SAME_STEP and truncated.any():
            final_obs = np.full(count, None, dtype=object)
            for b in np.flatnonzero(truncated):
                final_obs[b] = self.sim.obs[b].copy()
            infos = {"final_obs": final_obs, "_final_obs": truncated.copy(),
                     "final_info": self._infos(truncated), "_final_info": truncated.copy()}
            self.sim.reset(self._rngs, truncated)
        self._ended = (np.zeros(count, dtype=bool) if mode is AutoresetMode.SAME_STEP
                       else truncated.copy())
        infos.update(self._infos(np.ones(count, dtype=bool)))
        return (self.sim.obs.copy(), rewards, np.zeros(count, dtype=bool), truncated.copy(),
                infos)

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            return None
        if not self._started:
            raise RuntimeError("render() called before reset()")
        return tuple(self.sim.world(b).frame() for b in range(self.num_envs))

    @property
    def scenarios(self) -> list[Scenario]:
        """The scenario of each env's current episode."""
        return list(self.sim.scenarios)

    def _start_positions(self, positions: Any) -> np.ndarray | None:
        if positions is None:
            return None
        sc, count, n = self.sim.scenario, self.num_envs, self.sim.n
        try:
            p = np.asarray(positions, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"options['positions'] must be an array of numbers, got "
                            f"{positions!r}") from None
        if p.shape == (n, 2):
            return np.broadcast_to(check_positions(p, sc), (count, n, 2))
        if p.shape != (count, n, 2):
            raise ValueError(f"options['positions'] must have shape ({n}, 2) (every env) or "
                             f"({count}, {n}, 2) (one block per env), got {p.shape}")
        for b in range(count):
            try:
                check_positions(p[b], sc)
            except ValueError as err:
                raise ValueError(f"options['positions'][{b}] (env {b}): {err}") from None
        return p

    def _infos(self, mask: np.ndarray) -> dict[str, Any]:
        sim = self.sim
        values = {"time_cost": sim.time_cost, "rms_response_time": sim.rms_response_time,
                  "mass": sim.mass, "centroid": sim.centroid, "cost": sim.cost,
                  "dispatched": sim.dispatched, "accident_id": sim.accident_ids,
                  "accidents_reached": sim.accidents_reached}
        sc = sim.scenario
        if sc.robot_radius > 0:
            pairs = [team_separation(p, sc) for p in sim.positions]
            values["collisions"] = np.array([c for c, _ in pairs], dtype=np.int64)
            values["min_separation"] = np.array([m for _, m in pairs])
        out: dict[str, Any] = {}
        for key, value in values.items():
            out[key] = value.copy()
            out[f"_{key}"] = mask.copy()
        return out

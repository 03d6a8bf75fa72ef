"""``RobotVecEnv``: a stable-baselines3 ``VecEnv`` in which every robot of B worlds is a sub-env.

DESIGN.md ("Known traps") explains why this is not SuperSuit: SuperSuit → SB3 crashes when PPO is
seeded and reports the horizon as a true end, which breaks value bootstrapping.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from tocc_env.parallel_env import resolve_scenario
from tocc_env.scenario import Scenario
from tocc_env.scenarios import RandomizedFamily
from tocc_env.simulation import CoverageSim
from tocc_env.vector_env import Worlds, coverage_worlds

ScenarioSpec = str | Scenario | RandomizedFamily


def training_scenario(scenario: ScenarioSpec, *, n_robots: int = 4, **overrides: Any
                      ) -> Scenario | RandomizedFamily:
    """What an agent trains on: ``"randomized"`` means a :class:`RandomizedFamily` of ``n_robots``
    robots resampled at every reset (not one fixed draw, as ``scenarios.get`` gives); anything
    else goes through :func:`~tocc_env.parallel_env.resolve_scenario`."""
    if isinstance(scenario, str) and scenario == "randomized":
        return RandomizedFamily(n_robots, overrides)
    return resolve_scenario(scenario, overrides)


class RobotVecEnv(VecEnv):
    """B copies of the coverage world; each robot of each copy is one SB3 sub-env.

    One SB3 policy therefore acts for every robot from its own local observation (a shared policy,
    decentralized execution). Sub-env ``b * N + i`` is robot ``i`` of copy ``b``.

    ## Spaces
    Observation: ``Box(-inf, inf, (D,), float32)`` with D from
    :class:`~tocc_env.observation.ObservationLayout` (``n_neighbors``, ``risk_patch``), the same
    vector the ParallelEnv gives each agent. Action: ``Box(-1, 1, (2,), float32)``, the velocity
    command as a fraction of the robot's top speed (norm clipped to 1 by the dynamics).

    ## Rewards
    ``reward="team"`` (−H_t, every robot), ``"marginal"`` (H_t without robot i − H_t) or
    ``"cell"``, divided by ``reward_scale``; see :class:`~tocc_env.parallel_env.TOCCParallelEnv`.

    ## Action repeat
    Pass ``frame_skip=K`` (a scenario field): one step then lasts K·dt, the dynamics integrate
    exactly over it and the partition is computed once, so K = 10 is ~10× cheaper than acting
    every dt.

    ## Episode end and auto-reset
    All robots of a copy are truncated together at the horizon. Their infos then carry
    ``terminal_observation`` (the last observation), ``TimeLimit.truncated=True`` (so PPO and SAC
    bootstrap from the value of that observation instead of treating it as an end) and an
    ``episode`` entry (return, length, wall time) for SB3's logger; the copy is reset and the
    returned observation is the new episode's first.

    ## Seeding
    ``seed(s)`` (SB3 calls it from ``model.set_random_seed``) takes effect at the next ``reset()``:
    copy b is reset with seed ``s + b * N`` (its first sub-env's seed), exactly like
    ``TOCCParallelEnv.reset(seed=s + b * N)``; later auto-resets draw from the same generator, as
    the ParallelEnv's unseeded resets do. Same seed, same actions → bit-identical trajectories.

    ## Simulation
    All B copies run in one :class:`~tocc_env.vector_env.BatchedCoverageSim` (one partition call
    and one compiled observation pass per step for every copy), or, for scenarios with
    accidents, which it does not run, a :class:`~tocc_env.vector_env.CoverageSimLoop` of
    per-copy sims: ``self.sim`` either way.
    ``get_attr`` and ``env_method`` reach a copy through ``self.sim.world(b)``: a read-only
    snapshot on the batched path (``set_attr`` is refused there), the live sim on the loop path.

    ## Arguments
    ``RobotVecEnv(scenario="randomized", num_envs=8, *, n_robots=4, reward="team",
    reward_scale=1e4, n_neighbors=4, risk_patch=0, **overrides)``; ``scenario`` is a preset name
    (``"randomized"`` = a family resampled at each reset, see :func:`training_scenario`), a
    ``Scenario`` or a ``RandomizedFamily``; ``overrides`` are scenario fields (``frame_skip=10``).
    """

    def __init__(self, scenario: ScenarioSpec = "randomized", num_envs: int = 8, *,
                 n_robots: int = 4, reward: str = "team", reward_scale: float = 1e4,
                 n_neighbors: int = 4, risk_patch: int = 0, **overrides: Any):
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
        spec = training_scenario(scenario, n_robots=n_robots, **overrides)
        self.sim: Worlds = coverage_worlds(spec, num_envs, reward=reward,
                                           reward_scale=reward_scale, n_neighbors=n_neighbors,
                                           risk_patch=risk_patch)
        if not self.sim.scenario.saturate:
            raise ValueError("RobotVecEnv needs a saturated scenario (saturate=True): SB3 cannot "
                             "sample from an unbounded action box")
        self.n_copies, self.n_robots = num_envs, self.sim.n
        self.layout = self.sim.layout
        self.render_mode = None
        self._rngs = [seeding.np_random(None)[0] for _ in range(num_envs)]
        d = self.layout.size
        total = num_envs * self.n_robots
        self._returns = np.zeros(total)
        self._lengths = np.zeros(num_envs, dtype=int)
        self._t0 = np.zeros(num_envs)
        self._actions: np.ndarray | None = None
        super().__init__(total, spaces.Box(-np.inf, np.inf, (d,), np.float32),
                         spaces.Box(-1.0, 1.0, (2,), np.float32))

    @property
    def scenarios(self) -> list[Scenario]:
        """The scenario of each copy's current episode (a family draws a new one per episode)."""
        return list(self.sim.scenarios)

    # ---- VecEnv API ----------------------------------------------------------------------------
    def reset(self):
        n = self.n_robots
        for b in range(self.n_copies):
            seed = self._seeds[b * n]
            if seed is not None:
                self._rngs[b] = seeding.np_random(seed)[0]
        self._reset_copies(np.ones(self.n_copies, dtype=bool))
        self._reset_seeds()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._flat_obs()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=float).reshape(self.num_envs, 2)
        bad = ~np.isfinite(actions).all(axis=1)
        if bad.any():
            n = self.n_robots
            who = [f"{k} (copy {k // n} robot_{k % n})" for k in np.flatnonzero(bad)]
            raise ValueError(f"actions for sub-envs {who} contain NaN or inf")
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(): call step(actions)")
        n, b_count = self.n_robots, self.n_copies
        obs, rewards, truncated = self.sim.step(self._actions.reshape(b_count, n, 2))
        self._actions = None
        flat_rewards = rewards.reshape(-1)
        self._returns += flat_rewards
        self._lengths += 1
        dones = np.repeat(truncated, n)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if truncated.any():
            now = time.perf_counter()
            for b in np.flatnonzero(truncated):
                elapsed = now - self._t0[b]
                for i in range(n):
                    k = b * n + i
                    infos[k] = {
                        "terminal_observation": obs[b, i].copy(), "TimeLimit.truncated": True,
                        "episode": {"r": float(self._returns[k]), "l": int(self._lengths[b]),
                                    "t": round(float(elapsed), 6)},
                        "time_cost": float(self.sim.time_cost[b])}
            self._reset_copies(truncated)
        return self._flat_obs(), flat_rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``render_mode`` and attributes of this VecEnv are shared; others are read from each
        index's copy as a :class:`~tocc_env.simulation.CoverageSim` (e.g. ``"scenario"``,
        ``"time_cost"``)."""
        idx = list(self._get_indices(indices))
        if attr_name == "render_mode":
            return [self.render_mode for _ in idx]
        worlds = self._worlds(idx)
        if not hasattr(worlds[idx[0] // self.n_robots], attr_name):
            return [getattr(self, attr_name) for _ in idx]
        return [getattr(worlds[i // self.n_robots], attr_name) for i in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if not self.sim.live_worlds:
            raise AttributeError(f"set_attr({attr_name!r}): the copies share one "
                                 f"BatchedCoverageSim, whose per-copy views are read-only; set "
                                 f"attributes on venv.sim instead")
        for b in {i // self.n_robots for i in self._get_indices(indices)}:
            setattr(self.sim.world(b), attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None,
                   **method_kwargs) -> list[Any]:
        idx = self._get_indices(indices)
        worlds = self._worlds(idx)
        return [getattr(worlds[i // self.n_robots], method_name)(*method_args, **method_kwargs)
                for i in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        idx = range(self.num_envs)
        worlds = self._worlds(idx)
        frames = {b: world.frame() for b, world in worlds.items()}
        return [frames[i // self.n_robots] for i in idx]

    # ---- helpers -------------------------------------------------------------------------------
    def _worlds(self, indices: Iterable[int]) -> dict[int, CoverageSim]:
        """The copies behind sub-envs ``indices``, each fetched once (a snapshot costs a
        partition on the batched path)."""
        return {b: self.sim.world(b) for b in sorted({i // self.n_robots for i in indices})}

    def _flat_obs(self) -> np.ndarray:
        return self.sim.obs.reshape(self.num_envs, -1).copy()

    def _reset_copies(self, mask: np.ndarray) -> None:
        self.sim.reset(self._rngs, mask)
        rows = np.repeat(mask, self.n_robots)
        self._returns[rows] = 0.0
        self._lengths[mask] = 0
        self._t0[mask] = time.perf_counter()

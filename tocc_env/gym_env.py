"""``CoverageEnv``: the centralized Gymnasium env (``tocc_env/Coverage-v0``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tocc_env._validation import as_action, check_actions
from tocc_env.parallel_env import reset_positions, resolve_scenario
from tocc_env.scenario import Scenario, agent_names
from tocc_env.scenarios import RandomizedFamily
from tocc_env.shell import SimShell
from tocc_env.simulation import CoverageSim


class CoverageEnv(SimShell, gym.Env):
    """Time-optimal coverage, one agent commanding the whole robot team.

    ## Description
    The world of :class:`~tocc_env.parallel_env.TOCCParallelEnv` (generalized Voronoi coverage of
    a moving risk field by robots of different top speeds, Sun et al. 2022), seen by a single
    centralized controller.

    ## Action Space
    ``Box(-1, 1, (N, 2), float32)``: row i is robot i's velocity command as a fraction of its top
    speed (norm clipped to 1). Unbounded with the scenario field ``saturate=False``. NaN, inf or
    values outside the box raise ``ValueError``.

    ## Observation Space
    ``Box(-inf, inf, (N, D), float32)``: the robots' local observations stacked (row i is
    robot i's vector, entries documented in :class:`~tocc_env.observation.ObservationLayout`).

    ## Rewards
    −H_t / ``reward_scale`` (default 1e4) after every step.

    ## Starting State
    As the ParallelEnv: ``options={"positions": P}``, else the scenario's initial positions, else
    uniform in Q from the seed.

    ## Episode End
    Truncation at the horizon. With failures (scenario fields ``failures``, ``failure_rate``) the
    rows of failed robots keep their last values and their actions are ignored; the episode
    terminates when no robot is left (one, under the marginal reward).

    ## Info
    ``time_cost`` (H_t), ``rms_response_time`` (sqrt(H_t/M)), per robot ``mass`` (N,),
    ``centroid`` (N, 2), ``cost`` (N,), ``dispatched`` (N,), ``accident_id`` (N,) int64 (the
    index in ``env.unwrapped.accident_log`` of the accident each robot answers, −1 while it
    covers) and ``accidents_reached`` (how many accidents robots reached during the last step;
    phase 2, with the scenario field ``accident_rate`` > 0; see the ParallelEnv's docs). Numbers
    and fixed-shape arrays only, the same keys at every step; the records themselves are in
    ``env.unwrapped.accident_log``. Real robots add ``collisions`` and ``min_separation`` (with
    ``robot_radius`` > 0) and ``failed`` (N,) (with failures), as the ParallelEnv does.

    ## Errors
    As the ParallelEnv's: ``RuntimeError`` for ``step()`` before ``reset()`` or after the horizon,
    ``ValueError`` / ``TypeError`` naming the robot for a bad action, ``TypeError`` for reset
    options that are not a dict; a refused call changes nothing.

    ## Arguments
    ``gymnasium.make("tocc_env/Coverage-v0", scenario="paper", render_mode=None,
    reward_scale=1e4, n_neighbors=4, risk_patch=0, risk_map=0, risk_rate=False, **overrides)``;
    overrides are scenario fields.

    ## Version History
    - v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, scenario: str | Scenario | RandomizedFamily = "paper",
                 render_mode: str | None = None, *, reward_scale: float = 1e4,
                 n_neighbors: int = 4, risk_patch: int = 0, risk_map: int = 0,
                 risk_rate: bool = False, **overrides: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: "
                             f"{self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        self.sim = CoverageSim(resolve_scenario(scenario, overrides), reward="team",
                               reward_scale=reward_scale, n_neighbors=n_neighbors,
                               risk_patch=risk_patch, risk_map=risk_map, risk_rate=risk_rate)
        n, d = self.sim.n, self.sim.layout.size
        self._bound = 1.0 if self.sim.scenario.saturate else np.inf
        self.action_space = spaces.Box(-self._bound, self._bound, (n, 2), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (n, d), np.float32)
        self._names = agent_names(n)
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        start = reset_positions(options, self.sim)   # first: a refused reset changes nothing
        super().reset(seed=seed)
        obs = self.sim.reset(self.np_random, start)
        self._started = True
        return obs, self._info()

    def step(self, action):
        if not self._started:
            if self.sim.stats is None:
                raise RuntimeError("step() called before reset(): call env.reset() first")
            raise RuntimeError("the episode is over (truncated at the horizon, or terminated with "
                               "no robot left): call env.reset()")
        a = check_actions(as_action(action, "the team", (self.sim.n, 2)), self._names, self._bound)
        obs, rewards, truncated = self.sim.step(a)
        terminated = self.sim.team_lost
        if truncated or terminated:
            self._started = False
        if self.render_mode == "human":
            self.render()
        return obs, float(rewards[0]), terminated, truncated and not terminated, self._info()

    def _info(self) -> dict[str, Any]:
        st = self.sim.stats
        return {"time_cost": self.sim.time_cost, "rms_response_time": self.sim.rms_response_time,
                "mass": st.mass.copy(), "centroid": st.centroid.copy(), "cost": st.cost.copy(),
                "dispatched": self.sim.dispatched.copy(), "accident_id": self.sim.accident_ids(),
                "accidents_reached": len(self.sim.resolved), **self.sim.robot_extras()}

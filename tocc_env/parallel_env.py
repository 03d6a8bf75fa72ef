"""``TOCCParallelEnv``: the PettingZoo ParallelEnv shell around :class:`~tocc_env.simulation.CoverageSim`."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from tocc_env._validation import as_action, check_actions, check_keys, check_positions
from tocc_env.incidents import Accident
from tocc_env.scenario import Scenario, agent_names
from tocc_env.scenarios import RandomizedFamily
from tocc_env.scenarios import get as get_preset
from tocc_env.shell import SimShell
from tocc_env.simulation import CoverageSim


def resolve_scenario(scenario: str | Scenario | RandomizedFamily, overrides: dict[str, Any]
                     ) -> Scenario | RandomizedFamily:
    """A preset name, a Scenario or a family, with scenario-field ``overrides`` applied."""
    if isinstance(scenario, str):
        return get_preset(scenario, **overrides)
    if isinstance(scenario, Scenario):
        return scenario.replace(**overrides) if overrides else scenario
    if isinstance(scenario, RandomizedFamily):
        if overrides:
            return RandomizedFamily(scenario.n_robots, {**dict(scenario.changes), **overrides},
                                    obstacles=scenario.obstacles)
        return scenario
    raise TypeError(f"scenario must be a preset name ('paper', 'randomized'), a Scenario or a "
                    f"RandomizedFamily, got {type(scenario).__name__}")


def reset_positions(options: dict | None, sim: CoverageSim) -> np.ndarray | None:
    """Start positions from ``options={"positions": (N, 2)}``; other keys are ignored with a warning
    (PettingZoo's API test passes arbitrary ones)."""
    if options is not None and not isinstance(options, dict):
        raise TypeError(f"reset options must be a dict such as {{'positions': P}}, got "
                        f"{type(options).__name__}")
    if not options:
        return None
    unknown = sorted(set(options) - {"positions"})
    if unknown:
        warnings.warn(f"ignoring unknown reset options {unknown}; supported: ['positions']",
                      stacklevel=3)
    if "positions" not in options:
        return None
    return check_positions(options["positions"], sim.scenario)


class TOCCParallelEnv(SimShell, ParallelEnv):
    """Time-optimal coverage of a moving risk field by robots of different top speeds.

    ## Description
    N single-integrator robots ṗ_i = u_i + d(t) with top speeds v_i cover the square Q = [0, side]²
    whose risk density ψ(q, t) = φ + Σ_j A_j exp(−‖q − m_j(t)‖²/2σ_j²) moves with objects. Q is
    split by the *generalized Voronoi partition*: each point belongs to the robot that reaches it
    first, V_i = {q : ‖p_i − q‖/v_i ≤ ‖p_j − q‖/v_j}. The team minimizes the time-cost metric
    H_t = Σ_i ∫_{V_i} (‖p_i − q‖/v_i)² ψ dq (Sun et al., Sensors 2022, eq. 3); H_t / M is the mean
    squared time to reach an accident drawn from ψ. Agents are ``robot_0`` … ``robot_{N-1}``.

    ## Action Space
    Per robot ``Box(-1, 1, (2,), float32)``: the velocity command as a fraction of v_i; its norm
    is clipped to 1 (‖u_i‖ ≤ v_i). With the scenario field ``saturate=False`` the box is unbounded
    (the paper's unsaturated controller). Actions outside the box, NaN or inf raise ``ValueError``.
    Unicycles (``dynamics="unicycle"``, :mod:`tocc_env.unicycle`): the same box, read as (linear
    speed fraction of v_i, turn rate fraction of ``max_turn_rate``), integrated as exact arcs.
    With ``safety="barrier"`` a control-barrier filter (:mod:`tocc_env.safety`) changes the
    commands as little as it must to keep the robots' bodies (``robot_radius``) apart.

    ## Observation Space
    Per robot a float32 vector of its local Voronoi-cell view, documented entry by entry in
    :class:`~tocc_env.observation.ObservationLayout` (``env.layout``): own speed, position,
    centroid offset C_i − p_i, centroid velocity over the last step, mass and cost shares, the K
    nearest Voronoi neighbours (relative position, speed ratio, mask), elapsed fraction, the
    dispatched flag, optionally a P×P egocentric risk patch masked to the own cell
    (``risk_patch=P``), and optionally a coarse M×M egocentric map of ψ over the whole area
    (``risk_map=M``) with the rate at which each of its blocks changes (``risk_rate=True``).
    ``env.layout.unpack(obs, ...)`` decodes it to SI units.

    ## Rewards (``reward=``, divided by ``reward_scale``, default 1e4)
    - ``"team"`` (default): every robot gets −H_t.
    - ``"marginal"``: robot i gets the time cost it saves the team, H_t(without i) − H_t =
      Σ_{q∈V_i} (t_second(q)² − t_i(q)²) ψ(q) dA, a difference reward: local, and aligned with H_t
      for robot i's own action (H_t(without i) does not depend on p_i).
    - ``"cell"``: −(own cell cost). Misaligned: a robot lowers its own cost by ceding area to its
      neighbours; a prototype PPO trained on it ended worse than robots standing still.

    ## Starting State
    ``reset(options={"positions": P})`` with P of shape (N, 2), else the scenario's
    ``initial_positions``, else uniform in Q from the reset seed. A
    :class:`~tocc_env.scenarios.RandomizedFamily` draws a new world at every reset.

    ## Episode End
    Every agent is truncated at the horizon (``scenario.max_steps`` steps). With failures (the
    scenario fields ``failures`` and ``failure_rate``), a robot that fails during a step is
    terminated in that step and leaves ``env.agents``: it stops where it is, leaves the partition
    (the team re-covers), and must get no more actions. When none is left (one, under the
    marginal reward), every remaining agent is terminated.

    ## Accidents (phase 2, off by default)
    With the scenario field ``accident_rate`` > 0 accidents arrive as a Poisson process at sites
    drawn from ψ(·, t); ``env.add_accident(position)`` injects one by hand. The robot that gets
    there first flies to it at top speed, ignoring its action, stays ``dwell_time`` on site, then
    covers again; while it is away the partition leaves it out (unless
    ``dispatch_in_partition``). See :class:`~tocc_env.incidents.IncidentManager`.
    ``env.accident_log`` lists :class:`~tocc_env.incidents.Accident` records (``time``,
    ``position``, ``robot``, ``response_time`` …); ``env.accident_summary()`` reduces it.

    ## Info
    ``infos[agent]``: ``mass``, ``centroid``, ``cost`` of its cell, the team's ``time_cost`` H_t
    and ``rms_response_time`` sqrt(H_t/M), ``dispatched``, ``accident_id`` (the index in
    ``env.accident_log`` of the accident the robot answers, −1 while it covers) and
    ``accidents_reached`` (how many accidents robots reached during the last step). Only numbers
    and fixed-shape arrays, with the same keys, shapes and dtypes from reset to the horizon, so
    that clients which turn infos into arrays (TorchRL's ``PettingZooWrapper``, BenchMARL) can
    read them; the :class:`~tocc_env.incidents.Accident` records are in ``env.accident_log``.
    Real robots add, only where the scenario has them: ``collisions`` (pairs of robots closer than
    2·``robot_radius`` now) and ``min_separation`` (the least clearance ‖p_i − p_j‖ − 2r, m,
    capped at the side) with ``robot_radius`` > 0; ``failed`` with failures.

    ## Obstacles, non-convex areas and maps
    With the scenario fields ``obstacles`` or ``area`` (the maps ``"warehouse"``, ``"campus"``,
    ``"harbour"``, ``Scenario.from_geojson``, ``Scenario.from_image``), t_i(q) is the free-space
    shortest-path length over v_i (:mod:`tocc_env.geodesic`): cells, H_t, the rewards and the
    infos use it, ψ is zero outside free space, starts are drawn in free space, and a robot
    pushed into a wall slides along it. The observations' centroid is then the descent point
    (see ``ObservationLayout``).

    ## Limited sensing and communication
    With ``sensing_radius`` or ``comm_radius`` set, each robot's observation holds only what it
    senses and hears: its range-limited cell (:mod:`tocc_env.sensing`), the robots within
    communication range, ψ within sensing range (see ``ObservationLayout``). Rewards, H_t and
    the infos stay the true, global ones.

    ## Errors
    ``step()`` before ``reset()`` or after the horizon, and ``state()``, ``render()`` or
    ``add_accident()`` before ``reset()``: ``RuntimeError``. Actions with NaN, inf, outside the box
    or of the wrong shape: ``ValueError``, and non-numbers ``TypeError``, naming the robot; a
    missing or unknown agent: ``ValueError``; reset options that are not a dict: ``TypeError``;
    start positions outside Q, of the wrong shape or not finite: ``ValueError``; an action for a
    robot that has failed: ``ValueError`` naming it. A refused call
    changes nothing: the env's state and random stream are as before it.

    ## Arguments
    ``tocc_env.parallel_env(scenario="paper", render_mode=None, *, reward="team",
    reward_scale=1e4, n_neighbors=4, risk_patch=0, risk_map=0, risk_rate=False, **overrides)``; ``overrides`` are scenario
    fields (``dt=0.05``, ``speeds=[10.0] * 8`` …).

    ## Version History
    - v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "name": "tocc_coverage_v0",
                "is_parallelizable": True, "render_fps": 20}

    def __init__(self, scenario: str | Scenario | RandomizedFamily = "paper",
                 render_mode: str | None = None, *, reward: str = "team", reward_scale: float = 1e4,
                 n_neighbors: int = 4, risk_patch: int = 0, risk_map: int = 0,
                 risk_rate: bool = False, **overrides: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: "
                             f"{self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        self.sim = CoverageSim(resolve_scenario(scenario, overrides), reward=reward,
                               reward_scale=reward_scale, n_neighbors=n_neighbors,
                               risk_patch=risk_patch, risk_map=risk_map, risk_rate=risk_rate)
        self.layout = self.sim.layout
        n = self.sim.n
        self.possible_agents = agent_names(n)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        bound = 1.0 if self.sim.scenario.saturate else np.inf
        self._bound = bound
        obs_space = spaces.Box(-np.inf, np.inf, (self.layout.size,), np.float32)
        act_space = spaces.Box(-bound, bound, (2,), np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (self.sim.state_size(),), np.float32)
        self._np_random, _ = seeding.np_random(None)

    # ---- PettingZoo API -------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        self._agent_index(agent, "observation_space")
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        self._agent_index(agent, "action_space")
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        start = reset_positions(options, self.sim)   # first: a refused reset changes nothing
        if seed is not None:
            self._np_random, _ = seeding.np_random(seed)
        obs = self.sim.reset(self._np_random, start)
        self.agents = list(self.possible_agents)
        return self._obs_dict(obs), self._infos()

    def step(self, actions: dict[str, Any]):
        if self.sim.stats is None:
            raise RuntimeError("step() called before reset(): call env.reset() first")
        if not self.agents:
            raise RuntimeError("the episode is over (every agent truncated or terminated): call "
                               "env.reset()")
        obs, rewards, truncated = self.sim.step(self._action_array(actions))
        agents = self.agents
        if len(agents) == self.sim.n and not self.sim.failed_now:
            obs_d = self._obs_dict(obs)
            rew_d = dict(zip(agents, rewards.tolist()))
            term_d = dict.fromkeys(agents, self.sim.team_lost)
            infos = self._infos()
        else:
            rows = [self._index[a] for a in agents]
            obs_d = {a: obs[i] for a, i in zip(agents, rows)}
            rew_d = dict(zip(agents, rewards[rows].tolist()))
            gone = set(self.sim.failed_now)
            term_d = {a: self.sim.team_lost or i in gone for a, i in zip(agents, rows)}
            every = self.sim.robot_infos()
            infos = {a: every[i] for a, i in zip(agents, rows)}
        trunc_d = {a: truncated and not term_d[a] for a in agents}
        self.agents = [a for a in agents if not (term_d[a] or trunc_d[a])]
        if self.render_mode == "human":
            self.render()
        return obs_d, rew_d, term_d, trunc_d, infos

    def state(self) -> np.ndarray:
        if self.sim.stats is None:
            raise RuntimeError("state() called before reset()")
        return self.sim.state()

    def add_accident(self, position: tuple[float, float] | np.ndarray) -> Accident:
        """Inject an accident at ``position`` (x, y) in Q now; the robot that gets there first
        starts flying at the next step. Raises ``ValueError`` for a point outside Q."""
        if self.sim.stats is None:
            raise RuntimeError("add_accident() called before reset(): call env.reset() first")
        return self.sim.add_accident(position)

    def check_action(self, agent: str, action: Any) -> np.ndarray:
        """``agent``'s action as a float (2,) array, or the ``ValueError`` / ``TypeError`` that
        :meth:`step` would raise for it (the AEC form checks each action as it is given)."""
        self._agent_index(agent, "check_action")
        return check_actions(as_action(action, agent, (2,))[None], [agent], self._bound)[0]

    # ---- helpers --------------------------------------------------------------------------------
    def _agent_index(self, agent: str, where: str) -> int:
        try:
            return self._index[agent]
        except (KeyError, TypeError):
            raise ValueError(f"{where}: unknown agent {agent!r}; agents are "
                             f"{self.possible_agents[0]} … {self.possible_agents[-1]}") from None

    def _obs_dict(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.possible_agents, obs))

    def _infos(self) -> dict[str, dict[str, Any]]:
        return dict(zip(self.possible_agents, self.sim.robot_infos()))

    def _action_array(self, actions: dict[str, Any]) -> np.ndarray:
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        if len(self.agents) < len(self.possible_agents):
            return self._survivor_actions(actions)
        if actions.keys() != self._index.keys():
            check_keys(actions, self.agents, "agent")
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"missing actions for agents {missing}; every live agent must act")
        try:
            arr = np.array([actions[a] for a in self.possible_agents], dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (len(self.possible_agents), 2):
            # Find the culprit only on the slow path; the message names its agent.
            arr = np.empty((len(self.possible_agents), 2))
            for a, i in self._index.items():
                arr[i] = as_action(actions[a], a, (2,))
        return check_actions(arr, self.possible_agents, self._bound)


    def _survivor_actions(self, actions: dict[str, Any]) -> np.ndarray:
        """The (N, 2) actions once robots have failed: theirs are zero, and must not be sent."""
        live = set(self.agents)
        if actions.keys() != live:
            dead = [a for a in actions if a in self._index and a not in live]
            if dead:
                raise ValueError(f"agents {dead} have failed (terminated) and left the episode; "
                                 f"send actions for env.agents only: {self.agents}")
            check_keys(actions, self.agents, "agent")
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"missing actions for agents {missing}; every live agent must act")
        arr = np.zeros((len(self.possible_agents), 2))
        for a in self.agents:
            arr[self._index[a]] = as_action(actions[a], a, (2,))
        return check_actions(arr, self.possible_agents, self._bound)


class _CheckedAEC(parallel_to_aec_wrapper):
    """PettingZoo's parallel-to-AEC wrapper, checking each live agent's action as it is given.

    The wrapper keeps the actions until the last agent's turn runs the parallel step: a bad one
    kept from an earlier turn would make that turn fail again at every try, until reset."""

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            self.env.check_action(agent, action)
        super().step(action)


def aec_env(env: TOCCParallelEnv) -> AECEnv:
    """``env`` in PettingZoo's AEC form, order-enforced as ``parallel_to_aec`` gives it."""
    return OrderEnforcingWrapper(_CheckedAEC(env))

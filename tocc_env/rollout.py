"""Run a policy through a ParallelEnv episode and keep the traces that tables and figures need."""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

import numpy as np

from tocc_env.parallel_env import TOCCParallelEnv
from tocc_env.policy import Policy


@dataclass
class Episode:
    """Traces of one episode; index 0 is the state after reset (T env steps in all).

    ``times`` (T+1,) s; ``time_cost`` (T+1,) H_t; ``positions`` and ``centroids`` (T+1, N, 2) m;
    ``velocity`` (T, N, 2) the commanded u in m/s; ``frames`` RGB pictures if recorded;
    ``policy_seconds`` / ``env_seconds`` wall time spent in the policy and in the env.

    Real robots (defaults are neutral, so episodes of ideal points read as before):
    ``collisions`` (T+1,) int, pairs of robots closer than ``2·robot_radius`` at each recorded
    state, and ``min_separation`` (T+1,) m, the least clearance ‖p_i − p_j‖ − 2r (capped at the
    side) — both filled only when the scenario's ``robot_radius`` > 0, else empty arrays;
    ``failure_times`` (N,) s, when each robot fails (``inf``: never; empty when unknown);
    ``unsolved_filter_steps`` / ``filtered_steps``: steps in which the barrier filter's QP failed
    / in which it changed a command (0 without a filter). A failed robot stays in the (N, …)
    traces at the position where it stopped. An episode in which every robot has failed ends
    early: T is then the number of steps run, below ``scenario.max_steps``.
    """

    times: np.ndarray
    time_cost: np.ndarray
    positions: np.ndarray
    centroids: np.ndarray
    velocity: np.ndarray
    mass: np.ndarray
    policy_seconds: float
    env_seconds: float
    frames: list[np.ndarray] = field(default_factory=list)
    accident_log: list = field(default_factory=list)
    collisions: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    min_separation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    failure_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    unsolved_filter_steps: int = 0
    filtered_steps: int = 0

    @property
    def steps(self) -> int:
        return len(self.velocity)

    @property
    def mean_time_cost(self) -> float:
        """H_t averaged over the episode's steps (after each step)."""
        return float(self.time_cost[1:].mean())

    @property
    def final_time_cost(self) -> float:
        return float(self.time_cost[-1])

    @property
    def rms_response_time(self) -> float:
        """sqrt(mean H_t / mean M) over the episode, s."""
        return float(np.sqrt(self.time_cost[1:].mean() / self.mass[1:].mean()))

    @property
    def control_effort(self) -> float:
        """Mean over steps and robots of ‖u_i‖, m/s."""
        return float(np.linalg.norm(self.velocity, axis=-1).mean())


def run_episode(env: TOCCParallelEnv, policy: Policy, seed: int | None = None, *,
                frame_every: int = 0, frame_size: int = 384) -> Episode:
    """One episode from ``env.reset(seed=seed)``; the policy acts every ``policy.control_period``.

    ``frame_every`` > 0 records an RGB frame every that many env steps (and the last state).
    Once robots have failed, the policy sees and acts for ``env.agents`` only; the episode stops
    when no agent is left (every robot failed, or the horizon).
    """
    period = env.scenario.step_period
    repeat = round(policy.control_period / period)
    if repeat < 1 or abs(repeat * period - policy.control_period) > 1e-9 * max(1.0, repeat):
        raise ValueError(f"policy {policy.name!r} acts every {policy.control_period} s, which is not "
                         f"a whole number of env steps of {period} s")
    obs, _ = env.reset(seed=seed)
    policy.reset()
    sim = env.sim
    n, steps = sim.n, env.scenario.max_steps
    times = np.empty(steps + 1)
    cost = np.empty(steps + 1)
    mass = np.empty(steps + 1)
    pos = np.empty((steps + 1, n, 2))
    cen = np.empty((steps + 1, n, 2))
    vel = np.empty((steps, n, 2))
    frames: list[np.ndarray] = []
    sized = env.scenario.robot_radius > 0
    collisions = np.zeros(steps + 1 if sized else 0, dtype=np.int64)
    clearance = np.zeros(steps + 1 if sized else 0)

    def record(k: int) -> None:
        times[k], cost[k], mass[k] = sim.time, sim.time_cost, sim.stats.total_mass
        pos[k], cen[k] = sim.positions, sim.stats.centroid
        if sized:
            collisions[k], clearance[k] = sim.separation()
        if frame_every and (k % frame_every == 0 or k == steps):
            frames.append(sim.frame(frame_size))

    record(0)
    t_policy = t_env = 0.0
    actions = None
    done = steps
    for k in range(steps):
        if len(env.agents) < n:   # robots have failed: only the live agents see and act
            if not env.agents:
                done = k
                break
            obs = {a: obs[a] for a in env.agents}
            if k % repeat and actions is not None:
                actions = {a: actions[a] for a in env.agents if a in actions}
        if k % repeat == 0:
            t0 = _time.perf_counter()
            actions = policy(obs)
            t_policy += _time.perf_counter() - t0
        t0 = _time.perf_counter()
        obs, *_ = env.step(actions)
        t_env += _time.perf_counter() - t0
        vel[k] = sim.velocity
        record(k + 1)
    if done < steps:   # every robot failed: keep the steps that ran
        times, cost, mass = times[:done + 1], cost[:done + 1], mass[:done + 1]
        pos, cen, vel = pos[:done + 1], cen[:done + 1], vel[:done]
        collisions, clearance = collisions[:done + 1], clearance[:done + 1]
        if frame_every and done % frame_every:
            frames.append(sim.frame(frame_size))
    team = sim.team
    schedule = None if team is None else team.schedule
    failure_times = (np.full(n, np.inf) if schedule is None
                     else np.array(schedule.times, dtype=float))
    return Episode(times, cost, pos, cen, vel, mass, t_policy, t_env, frames,
                   list(env.accident_log), collisions, clearance, failure_times,
                   0 if team is None else int(team.unsolved_steps),
                   0 if team is None else int(team.filtered_steps))

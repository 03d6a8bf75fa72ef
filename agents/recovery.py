"""How a team recovers from a robot failure: the jump in H_t and the time back to a local optimum.

:func:`failure_recovery` reads an :class:`~tocc_env.rollout.Episode` in which at least one robot
failed and measures, at the *first* failure time ``t_f``:

``jump``
    ``H_t(after) / H_t(before) − 1``, with *before* the last recorded state at or before ``t_f``
    (every robot alive) and *after* the first recorded state after it (the failed robot out of the
    partition). The two states are one env step apart, so the jump also holds one step of motion
    and of the density's drift (both tiny against losing a robot's cell).

``recovery_time``
    Sampled every ``sample_every`` s from *after* on: at each sample time τ, the post-failure local
    optimum ``H*(τ)`` is the time cost reached by the generalized Lloyd map ``p ← C(p)``
    (every surviving robot teleported onto its cell's centroid, repeatedly) started from the
    survivors' actual positions at τ, with the density frozen at ψ(·, τ), until no centroid moves
    more than ``move_tol`` (1e-3 m) or after ``max_iterations`` (200) iterations. Failed robots stay
    out of the partition (they own nothing). ``recovery_time = τ − t_f`` at the first sample with
    ``H_t(τ) ≤ (1 + tolerance)·H*(τ)``: the time the team takes to come back within ``tolerance``
    of the local optimum of the basin it is in, not of the best configuration of the survivors (a
    team can recover into a worse basin). ``None`` when no sample is within tolerance by the end of
    the episode (a later failure does not reset the clock; samples then use the survivors of τ).

The Lloyd optimum ignores the robots' size, dynamics, safety filter and sensing ranges: it is the
coverage optimum of ideal points, so on a real-robot scenario it measures recovery against what
the coverage metric alone allows. It uses the same partition kernel and quadrature grid as the
env, so ``H*(τ) ≤ H_t(τ)`` holds up to the grid's quadrature (each Lloyd step lowers H_t of the
continuous problem; on the grid a converged step can rise by a few parts in 10⁵).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tocc_env.partition import partition
from tocc_env.rollout import Episode
from tocc_env.scenario import Scenario

MAX_ITERATIONS = 200
MOVE_TOL = 1e-3   # m


def local_optimum(positions: np.ndarray, speeds: np.ndarray, density: np.ndarray, side: float,
                  active: np.ndarray | None = None, *, max_iterations: int = MAX_ITERATIONS,
                  move_tol: float = MOVE_TOL) -> tuple[float, np.ndarray, int]:
    """The generalized Lloyd map ``p ← C(p)`` from ``positions`` with ``density`` fixed:
    ``(H_t at the last positions, those positions (N, 2), iterations)``. Inactive robots stay
    where they are and own nothing; a robot whose cell holds no mass keeps its position."""
    p = np.array(positions, dtype=float)
    act = np.ones(len(p), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    stats = partition(p, speeds, density, side, active=act)
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        target = np.where(act[:, None], stats.centroid, p)
        move = float(np.max(np.hypot(*(target - p).T))) if len(p) else 0.0
        p = target
        stats = partition(p, speeds, density, side, active=act)
        if move < move_tol:
            break
    return stats.time_cost, p, iterations


def failure_recovery(episode: Episode, scenario: Scenario, *, tolerance: float = 0.05,
                     sample_every: float = 0.25, max_iterations: int = MAX_ITERATIONS,
                     move_tol: float = MOVE_TOL, full: bool = False) -> dict[str, Any]:
    """The jump in H_t at an episode's first failure and the time to recover (module doc).

    Returns a dict: ``failure_time`` (s), ``failed_robots`` (those failing at that time),
    ``h_before``, ``h_after``, ``jump``, ``recovery_time`` (s after the failure, ``None`` if never),
    ``h_optimum_at_recovery`` (``H*`` at that sample, ``None`` if never), ``tolerance``,
    ``sample_every`` and ``samples``: one dict per sample examined, ``time``, ``time_cost``
    (the episode's H_t), ``optimum`` (H*) and ``iterations``. Sampling stops at the recovery
    unless ``full`` (then it runs to the end of the episode).

    Raises ``ValueError`` when no robot failed within the episode's recorded times, or for a
    ``tolerance`` < 0 or a ``sample_every`` that is not positive.
    """
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be a finite number ≥ 0, got {tolerance!r}")
    if not (math.isfinite(sample_every) and sample_every > 0):
        raise ValueError(f"sample_every must be a positive number of seconds, got {sample_every!r}")
    times = np.asarray(episode.times)
    fail = np.asarray(episode.failure_times, dtype=float)
    if fail.size == 0 or not (fail <= times[-1]).any():
        raise ValueError("no robot failed within this episode (failure_times are all after its "
                         "last recorded time, or unknown)")
    t_f = float(fail[fail <= times[-1]].min())
    # The failure lies in (t_k, t_{k+1}]: k is the last state with every robot alive.
    after = int(np.searchsorted(times, t_f, side="left"))
    before = after - 1
    if before < 0:
        raise ValueError(f"the first failure (t = {t_f} s) is not after the episode's start")
    h_before, h_after = float(episode.time_cost[before]), float(episode.time_cost[after])
    speeds = scenario.speeds_array
    period = float(times[1] - times[0]) if len(times) > 1 else scenario.step_period
    stride = max(1, round(sample_every / period))
    samples: list[dict[str, Any]] = []
    recovery = optimum_at = None
    for j in range(after, len(times), stride):
        tau = float(times[j])
        alive = ~(fail <= tau)
        if not alive.any():
            break
        h_star, _, iterations = local_optimum(episode.positions[j], speeds, scenario.risk.grid(tau),
                                              scenario.side, alive, max_iterations=max_iterations,
                                              move_tol=move_tol)
        h = float(episode.time_cost[j])
        samples.append({"time": tau, "time_cost": h, "optimum": h_star, "iterations": iterations})
        if recovery is None and h <= (1.0 + tolerance) * h_star:
            recovery, optimum_at = tau - t_f, h_star
            if not full:
                break
    return {"failure_time": t_f, "failed_robots": [int(i) for i in np.flatnonzero(fail == t_f)],
            "h_before": h_before, "h_after": h_after, "jump": h_after / h_before - 1.0,
            "recovery_time": recovery, "h_optimum_at_recovery": optimum_at,
            "tolerance": float(tolerance), "sample_every": stride * period, "samples": samples}

"""What the benchmark scripts share: the timer, and one-step closures for the single envs."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

import tocc_env
from tocc_env.scenario import Scenario


def timed_steps(step: Callable[[], None], seconds: float, repeats: int) -> tuple[float, float]:
    """Median and best seconds per call over ``repeats`` runs of about ``seconds`` each, after a
    warm-up (the best is the steadier figure where other jobs share the cores)."""
    return timed_interleaved({"step": step}, seconds, repeats)["step"]


def timed_interleaved(steps: dict[str, Callable[[], None]], seconds: float, repeats: int
                      ) -> dict[str, tuple[float, float]]:
    """:func:`timed_steps` for several callables at once, their runs taken in turn (one run of
    each per round), so that a change in the machine's load falls on all of them alike and
    their ratios stay steady."""
    counts = {}
    for name, step in steps.items():
        t0 = time.perf_counter()
        step()
        step()
        per = max((time.perf_counter() - t0) / 2, 1e-7)
        counts[name] = max(3, int(seconds / per))
    samples: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(repeats):
        for name, step in steps.items():
            t0 = time.perf_counter()
            for _ in range(counts[name]):
                step()
            samples[name].append((time.perf_counter() - t0) / counts[name])
    return {name: (statistics.median(s), min(s)) for name, s in samples.items()}


def parallel_env_step(sc: Scenario, **options: Any) -> Callable[[], None]:
    """One ``ParallelEnv.step`` per call (fixed actions), resetting at the horizon; ``options``
    are the env's (``risk_map=8``, ...)."""
    env = tocc_env.parallel_env(sc, **options)
    env.reset(seed=0)
    actions = {a: np.array([0.3, -0.2], np.float32) for a in env.possible_agents}

    def step() -> None:
        if not env.agents:
            env.reset()
        env.step(actions)
    return step


def gym_env_step(sc: Scenario) -> Callable[[], None]:
    """One step of ``gymnasium.make("tocc_env/Coverage-v0")`` per call, resetting at the horizon."""
    env = gymnasium.make("tocc_env/Coverage-v0", scenario=sc)
    env.reset(seed=0)
    team = np.tile(np.array([0.3, -0.2], np.float32), (sc.n_robots, 1))

    def step() -> None:
        if env.step(team)[3]:
            env.reset()
    return step

"""Scenario presets: the paper's Section 5 and a randomized family for training agents that generalize.

- :func:`paper` — 100 m square, robots of 8, 10, 12, 9 m/s, the two moving objects exactly as
  printed, φ = 0.1, d = (sin t, cos t), ρ = 1.2, uniform random starts, 1 m grid, dt = 0.01 s, 60 s.
- :func:`randomized` — one draw of the family (2–16 robots, 0–5 objects on circular, bouncing
  linear or waypoint paths, random amplitudes and widths); :class:`RandomizedFamily` resamples a
  scenario of fixed team size at every env reset.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tocc_env._validation import check_keys, positive_int
from tocc_env.paths import CirclePath, LinearPath, WaypointPath
from tocc_env.risk import RiskObject
from tocc_env.scenario import Scenario


def paper(**changes: Any) -> Scenario:
    """The simulation of Section 5 of Sun et al. (2022), with DESIGN.md's resolutions of its gaps."""
    objects = (
        # x1 = 30 − 10 sin(t/15), y1 = 30 + 10 cos(t/15): a circle of radius 10 entered at phase π/2.
        RiskObject(5.0, 10.0, CirclePath((30.0, 30.0), 10.0, 1.0 / 15.0, math.pi / 2)),
        # x2 = y2 = 90 − 0.5 t.
        RiskObject(3.0, 10.0, LinearPath((90.0, 90.0), (-0.5, -0.5))),
    )
    base = Scenario(
        name="paper", side=100.0, speeds=(8.0, 10.0, 12.0, 9.0), initial_positions=None,
        base_risk=0.1, objects=objects, disturbance=1.0, disturbance_frequency=1.0, rho=1.2,
        dt=0.01, frame_skip=1, horizon=60.0, resolution=100,
    )
    return base.replace(**changes) if changes else base


def _random_object(rng: np.random.Generator, side: float) -> RiskObject:
    amplitude = float(rng.uniform(1.0, 6.0))
    sigma = float(rng.uniform(0.05, 0.15) * side)
    kind = rng.integers(3)
    if kind == 0:
        radius = float(rng.uniform(0.05, 0.25) * side)
        center = tuple(float(c) for c in rng.uniform(radius, side - radius, size=2))
        path = CirclePath(center, radius, float(rng.choice([-1, 1]) * rng.uniform(0.02, 0.12)),
                          float(rng.uniform(0, 2 * math.pi)))
    elif kind == 1:
        speed = rng.uniform(0.1, 1.5)
        angle = rng.uniform(0, 2 * math.pi)
        path = LinearPath(tuple(float(c) for c in rng.uniform(0, side, size=2)),
                          (float(speed * math.cos(angle)), float(speed * math.sin(angle))), bounce=True)
    else:
        points = tuple(tuple(float(c) for c in p) for p in rng.uniform(0.1 * side, 0.9 * side,
                                                                        size=(int(rng.integers(2, 5)), 2)))
        path = WaypointPath(points, float(rng.uniform(0.2, 1.5)))
    return RiskObject(amplitude, sigma, path)


def randomized(seed: int | np.random.Generator | None = None, *, n_robots: int | None = None,
               **changes: Any) -> Scenario:
    """One scenario of the randomized family (``n_robots`` fixes the team size, else 2–16).

    Top speeds 5–14 m/s, 0–5 objects (amplitude 1–6, σ 5–15 % of the side), φ 0.05–0.2, a
    disturbance of amplitude 0–1 m/s with ρ = 1.2 × that + 0.2; other fields as in :func:`paper`.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    n = int(rng.integers(2, 17)) if n_robots is None else positive_int(n_robots, "n_robots")
    side = 100.0
    speeds = tuple(float(v) for v in np.round(rng.uniform(5.0, 14.0, size=n), 2))
    objects = tuple(_random_object(rng, side) for _ in range(int(rng.integers(0, 6))))
    amplitude = float(rng.uniform(0.0, 1.0))
    base = Scenario(
        name="randomized", side=side, speeds=speeds, base_risk=float(rng.uniform(0.05, 0.2)),
        objects=objects, disturbance=amplitude, disturbance_frequency=float(rng.uniform(0.3, 1.5)),
        rho=1.2 * amplitude + 0.2, dt=0.01, horizon=60.0, resolution=100,
    )
    return base.replace(**changes) if changes else base


@dataclass(frozen=True)
class RandomizedFamily:
    """A family that draws a fresh :func:`randomized` scenario (of ``n_robots`` robots) at each reset.

    Pass it as ``scenario=`` to an env: the agent set stays fixed, the world changes every episode.
    ``changes`` are applied to every draw (e.g. ``{"frame_skip": 10}``).
    """

    n_robots: int = 4
    changes: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        positive_int(self.n_robots, "n_robots")
        if isinstance(self.changes, dict):
            object.__setattr__(self, "changes", tuple(sorted(self.changes.items())))
        self.sample(np.random.default_rng(0))  # validates the changes once, here

    def sample(self, rng: np.random.Generator) -> Scenario:
        return randomized(rng, n_robots=self.n_robots, **dict(self.changes))


PRESETS: dict[str, Callable[..., Scenario]] = {"paper": paper, "randomized": randomized}


def get(name: str, **changes: Any) -> Scenario:
    """A preset by name: ``"paper"`` or ``"randomized"`` (seeded draw: pass ``seed=``)."""
    if name not in PRESETS:
        check_keys({name: None}, PRESETS, "scenario preset")
    return PRESETS[name](**changes)

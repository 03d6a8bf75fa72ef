"""Scenario presets: the paper's Section 5, randomized families for training agents that
generalize, and three maps with obstacles.

- :func:`paper` — 100 m square, robots of 8, 10, 12, 9 m/s, the two moving objects exactly as
  printed, φ = 0.1, d = (sin t, cos t), ρ = 1.2, uniform random starts, 1 m grid, dt = 0.01 s, 60 s.
- :func:`randomized` — one draw of the family (2–16 robots, 0–5 objects on circular, bouncing
  linear or waypoint paths, random amplitudes and widths); :class:`RandomizedFamily` resamples a
  scenario of fixed team size at every env reset.
- :func:`randomized_obstacles` (preset ``"randomized-obstacles"``) — a :func:`randomized` draw
  (the same robots and risk from the same seed) plus 3–10 random obstacles (rectangles, rotated
  walls, triangles, convex pentagons; ≤ 54 vertices) that leave the free space connected;
  ``RandomizedFamily(obstacles=True)`` resamples those.
- :func:`warehouse`, :func:`campus`, :func:`harbour` — the packaged GeoJSON maps of
  :mod:`tocc_env.maps` (100 m, 4 robots at the paper's speeds, timing and disturbance, moving
  risk objects along aisles, paths and fairways, and a static risk layer): rows of racks,
  buildings, and a bay whose coastline is a non-convex area.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tocc_env import maps as _maps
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


# Obstacles of the randomized family keep passages at least twice this wide (a fraction of the
# side): the free space minus the obstacles grown by it must stay in one piece as well.
_CLEARANCE = 0.015
_OBSTACLE_TRIES = 50


def _random_obstacle(rng: np.random.Generator, side: float) -> tuple[tuple[float, float], ...]:
    """One obstacle: an axis-aligned box, a rotated wall, a triangle or a convex pentagon."""
    kind = int(rng.integers(4))
    cx, cy = (float(c) for c in rng.uniform(0.1 * side, 0.9 * side, size=2))
    if kind == 0:
        w, h = (float(v) for v in rng.uniform(0.04 * side, 0.2 * side, size=2))
        pts = [(cx - w / 2, cy - h / 2), (cx + w / 2, cy - h / 2), (cx + w / 2, cy + h / 2),
               (cx - w / 2, cy + h / 2)]
    elif kind == 1:
        length = float(rng.uniform(0.1 * side, 0.3 * side))
        width = float(rng.uniform(0.02 * side, 0.06 * side))
        a = float(rng.uniform(0.0, math.pi))
        c, s = math.cos(a), math.sin(a)
        pts = [(cx + c * u - s * v, cy + s * u + c * v)
               for u, v in ((-length / 2, -width / 2), (length / 2, -width / 2),
                            (length / 2, width / 2), (-length / 2, width / 2))]
    else:
        # Vertices in angular order on a circle (so convex), each jittered within its sector.
        k = 3 if kind == 2 else 5
        radius = float(rng.uniform(0.04 * side, 0.12 * side))
        start = float(rng.uniform(0.0, 2.0 * math.pi))
        jitter = rng.uniform(-0.3, 0.3, size=k) * (2.0 * math.pi / k)
        pts = [(cx + radius * math.cos(start + 2.0 * math.pi * j / k + float(jitter[j])),
                cy + radius * math.sin(start + 2.0 * math.pi * j / k + float(jitter[j])))
               for j in range(k)]
    return tuple((round(x, 3), round(y, 3)) for x, y in pts)


def _random_obstacles(rng: np.random.Generator, side: float,
                      keep_free: tuple[tuple[float, float], ...] = ()
                      ) -> tuple[tuple[tuple[float, float], ...], ...]:
    """3–10 obstacles inside Q, each redrawn (up to 50 times, else left out) while it would cut
    the free space into pieces, leave a passage narrower than 2·_CLEARANCE·side, or cover a
    point of ``keep_free``."""
    from shapely import Point, Polygon, box
    from shapely.ops import unary_union

    square = box(0.0, 0.0, side, side)
    clearance = _CLEARANCE * side
    points = [Point(p) for p in keep_free]
    placed: list = []
    out = []
    for _ in range(int(rng.integers(3, 11))):
        for _ in range(_OBSTACLE_TRIES):
            pts = _random_obstacle(rng, side)
            shape = Polygon(pts)
            if not square.contains(shape) or any(shape.buffer(clearance).covers(q) for q in points):
                continue
            free = square.difference(unary_union([*placed, shape]))
            grown = square.difference(unary_union([*placed, shape]).buffer(clearance))
            if all(isinstance(f, Polygon) and not f.is_empty for f in (free, grown)):
                placed.append(shape)
                out.append(pts)
                break
    return tuple(out)


def randomized_obstacles(seed: int | np.random.Generator | None = None, *,
                         n_robots: int | None = None, **changes: Any) -> Scenario:
    """One world of the randomized obstacle family: :func:`randomized` drawn from ``seed`` (the
    same team, risk and disturbance as ``randomized(seed)``), then 3–10 obstacles drawn from the
    same generator: axis-aligned boxes (4–20 % of the side), rotated walls (10–30 % long, 2–6 %
    wide), triangles and convex pentagons (circumradius 4–12 %), inside Q, possibly
    overlapping, each redrawn while it would disconnect the free space, leave a passage under
    3 % of the side, or cover a start in ``changes["initial_positions"]``. At most 50 obstacle
    vertices (54 with the square). Its name is ``"randomized-obstacles"``."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    base = randomized(rng, n_robots=n_robots)
    starts = changes.get("initial_positions")
    starts = () if starts is None else tuple((float(p[0]), float(p[1])) for p in starts)
    obstacles = _random_obstacles(rng, base.side, starts)
    return base.replace(**{"name": "randomized-obstacles", "obstacles": obstacles, **changes})


@functools.cache
def _map(name: str) -> Scenario:
    return _maps.load(name)


def warehouse(**changes: Any) -> Scenario:
    """The warehouse map: ten 3 m × 30 m racks in two rows of five (14 m aisles, a 10 m cross
    aisle, a dock road along the north wall), forklifts and a tugger train in the aisles, risk
    at the loading docks, the packing stations, the charger and the battery store."""
    base = _map("warehouse")
    return base.replace(**changes) if changes else base


def campus(**changes: Any) -> Scenario:
    """The campus map: eight buildings (rectangles, L- and T-shapes, a rotated laboratory, a
    pentagonal pavilion) around a quad, a crowd, a maintenance cart and a delivery van on the
    ring road, risk on the quad, the car-park road, at the café and the bus stop."""
    base = _map("campus")
    return base.replace(**changes) if changes else base


def harbour(**changes: Any) -> Scenario:
    """The harbour map: a bay whose coastline is the (non-convex) area, two piers, a moored ship,
    a breakwater across the harbour mouth and an island; a ferry, a patrol boat and a tug, risk
    in the shipping channel, at the fuel dock and the slipway."""
    base = _map("harbour")
    return base.replace(**changes) if changes else base


@dataclass(frozen=True)
class RandomizedFamily:
    """A family that draws a fresh :func:`randomized` scenario (of ``n_robots`` robots) at each reset.

    Pass it as ``scenario=`` to an env: the agent set stays fixed, the world changes every episode.
    ``changes`` are applied to every draw (e.g. ``{"frame_skip": 10}``). With ``obstacles`` the
    draws are :func:`randomized_obstacles` worlds instead (the same robots and risk from the same
    generator state, plus obstacles).
    """

    n_robots: int = 4
    changes: tuple[tuple[str, Any], ...] = ()
    obstacles: bool = False

    def __post_init__(self) -> None:
        positive_int(self.n_robots, "n_robots")
        if isinstance(self.changes, dict):
            object.__setattr__(self, "changes", tuple(sorted(self.changes.items())))
        if not isinstance(self.obstacles, (bool, np.bool_)):
            raise TypeError(f"obstacles must be a bool, got {self.obstacles!r}")
        object.__setattr__(self, "obstacles", bool(self.obstacles))
        self.sample(np.random.default_rng(0))  # validates the changes once, here

    def sample(self, rng: np.random.Generator) -> Scenario:
        draw = randomized_obstacles if self.obstacles else randomized
        return draw(rng, n_robots=self.n_robots, **dict(self.changes))


PRESETS: dict[str, Callable[..., Scenario]] = {
    "paper": paper, "randomized": randomized, "randomized-obstacles": randomized_obstacles,
    "warehouse": warehouse, "campus": campus, "harbour": harbour,
}


def get(name: str, **changes: Any) -> Scenario:
    """A preset by name: ``"paper"``, ``"randomized"`` or ``"randomized-obstacles"`` (seeded
    draws: pass ``seed=``), or a map: ``"warehouse"``, ``"campus"``, ``"harbour"``."""
    if name not in PRESETS:
        check_keys({name: None}, PRESETS, "scenario preset")
    return PRESETS[name](**changes)

"""Trajectories of the moving risk objects: circles, bouncing straight lines, waypoint loops.

Each path is a frozen dataclass with ``position(t, side) -> (x, y)`` and a ``kind`` tag used by the
dict / TOML form (``{"kind": "circle", "center": [30, 30], ...}``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from tocc_env._validation import check_keys, finite_float, point, positive_float


@dataclass(frozen=True)
class CirclePath:
    """``m(t) = center + radius·(cos(ωt + phase), sin(ωt + phase))``."""

    center: tuple[float, float]
    radius: float
    omega: float
    phase: float = 0.0
    kind: ClassVar[str] = "circle"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", point(self.center, "circle path center"))
        object.__setattr__(self, "radius", finite_float(self.radius, "circle path radius", minimum=0.0))
        object.__setattr__(self, "omega", finite_float(self.omega, "circle path omega"))
        object.__setattr__(self, "phase", finite_float(self.phase, "circle path phase"))

    def position(self, t: float, side: float) -> tuple[float, float]:
        angle = self.omega * t + self.phase
        return (self.center[0] + self.radius * math.cos(angle),
                self.center[1] + self.radius * math.sin(angle))


def _bounce(u: float, side: float) -> float:
    # Reflection off both walls is a triangle wave of period 2·side.
    m = u % (2.0 * side)
    return m if m <= side else 2.0 * side - m


@dataclass(frozen=True)
class LinearPath:
    """``m(t) = start + velocity·t``, reflected off the walls of Q when ``bounce`` (the default)."""

    start: tuple[float, float]
    velocity: tuple[float, float]
    bounce: bool = True
    kind: ClassVar[str] = "linear"

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", point(self.start, "linear path start"))
        object.__setattr__(self, "velocity", point(self.velocity, "linear path velocity"))
        if not isinstance(self.bounce, bool):
            raise TypeError(f"linear path bounce must be a bool, got {self.bounce!r}")

    def position(self, t: float, side: float) -> tuple[float, float]:
        x = self.start[0] + self.velocity[0] * t
        y = self.start[1] + self.velocity[1] * t
        if self.bounce:
            return _bounce(x, side), _bounce(y, side)
        return x, y


@dataclass(frozen=True)
class WaypointPath:
    """Constant-speed travel along the closed polygon through ``waypoints`` (looping)."""

    waypoints: tuple[tuple[float, float], ...]
    speed: float
    kind: ClassVar[str] = "waypoints"

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise ValueError(f"waypoint path needs at least 2 waypoints, got {len(self.waypoints)}")
        pts = tuple(point(p, f"waypoint {k}") for k, p in enumerate(self.waypoints))
        object.__setattr__(self, "waypoints", pts)
        object.__setattr__(self, "speed", positive_float(self.speed, "waypoint path speed"))
        # The legs and the perimeter, once: position() runs for every object at every step.
        legs = tuple((a, b, math.hypot(b[0] - a[0], b[1] - a[1]))
                     for a, b in zip(pts, pts[1:] + pts[:1]))
        object.__setattr__(self, "_legs", legs)
        object.__setattr__(self, "_perimeter", sum(length for _, _, length in legs))
        if self._perimeter == 0.0:
            raise ValueError("waypoint path waypoints are all the same point")

    def position(self, t: float, side: float) -> tuple[float, float]:
        s = (self.speed * t) % self._perimeter
        for a, b, length in self._legs:
            if s <= length and length > 0.0:
                f = s / length
                return a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])
            s -= length
        return self.waypoints[0]


Path = CirclePath | LinearPath | WaypointPath
PATH_KINDS: dict[str, type] = {cls.kind: cls for cls in (CirclePath, LinearPath, WaypointPath)}


def path_from_dict(data: dict[str, Any]) -> Path:
    """Build a path from ``{"kind": ..., **fields}``; unknown kinds or keys raise ``ValueError``."""
    if not isinstance(data, dict) or "kind" not in data:
        raise ValueError(f"a path must be a table with a 'kind' key ({sorted(PATH_KINDS)}), got {data!r}")
    kind = data["kind"]
    if kind not in PATH_KINDS:
        raise ValueError(f"unknown path kind {kind!r}; allowed: {sorted(PATH_KINDS)}")
    cls = PATH_KINDS[kind]
    names = [f.name for f in fields(cls)]
    body = {k: v for k, v in data.items() if k != "kind"}
    check_keys(body, names, f"{kind} path")
    if cls is WaypointPath and "waypoints" in body:
        body["waypoints"] = tuple(tuple(p) for p in body["waypoints"])
    return cls(**body)


def path_to_dict(path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": path.kind}
    for f in fields(path):
        value = getattr(path, f.name)
        out[f.name] = [list(p) for p in value] if f.name == "waypoints" else (
            list(value) if isinstance(value, tuple) else value)
    return out

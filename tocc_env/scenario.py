"""``Scenario``: what the world is (area, robots, risk field, disturbance, timing), validated.

A scenario is a frozen dataclass. Build one from keywords, from a dict or a TOML file (unknown keys
are rejected with the closest allowed name), or from a preset in :mod:`tocc_env.scenarios`;
``scenario.replace(**changes)`` returns a validated copy.
"""

from __future__ import annotations

import difflib
import math
import sys
from dataclasses import dataclass, field, fields
from dataclasses import replace as _dc_replace
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from tocc_env._validation import (
    check_keys,
    finite_float,
    point,
    positive_float,
    positive_int,
)
from tocc_env.geometry import check_world, free_space, polygon, square
from tocc_env.risk import RiskObject
from tocc_env.unicycle import DEFAULT_MAX_TURN_RATE

DYNAMICS = ("single_integrator", "unicycle")
SAFETY = ("none", "barrier")


def choose(value: Any, allowed: tuple[str, ...], name: str) -> str:
    """``value`` if it is one of ``allowed``, else a ``ValueError`` suggesting the closest."""
    if value not in allowed:
        close = difflib.get_close_matches(str(value), allowed, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown {name} {value!r}{hint}; allowed: {list(allowed)}")
    return value


@dataclass(frozen=True)
class Scenario:
    """A time-optimal coverage task.

    Fields:
        name: label used in tables and file names.
        side: side of the square area Q = [0, side]², m.
        speeds: top speed v_i of each robot, m/s (one entry per robot; N = len(speeds)).
        initial_positions: (N, 2) start positions in Q, or ``None`` to draw them uniformly in Q
            from the env's seed at every reset.
        base_risk: the constant risk φ(q).
        objects: the moving risk objects (:class:`~tocc_env.risk.RiskObject`).
        disturbance: amplitude A of the input disturbance d(t) = A·(sin ωt, cos ωt), m/s.
        disturbance_frequency: ω, rad/s.
        rho: the bound ρ > ‖d‖ known to robust controllers, m/s.
        dt: control period, s (the simulator's step; the partition is recomputed every env step).
        frame_skip: control periods per env step (action repeat); an env step lasts dt·frame_skip.
        horizon: episode length, s (a whole number of env steps).
        resolution: grid cells per side of the midpoint quadrature grid.
        saturate: clip ‖u_i‖ to v_i (actions are fractions of v_i in [-1, 1]); ``False`` gives an
            unbounded action space, the paper's unsaturated setting.
        accident_rate: Poisson rate of accidents, 1/s (0 = phase 1 only).
        dwell_time: time a dispatched robot stays at an accident site, s.
        dispatch_in_partition: keep a dispatched robot in the partition while it is away.
        dynamics: ``"single_integrator"`` (ṗ = u + d, actions are velocity fractions) or
            ``"unicycle"`` (state (x, y, θ); actions are a linear speed fraction of v_i and an
            angular rate fraction of ``max_turn_rate``; see :mod:`tocc_env.unicycle`).
        max_turn_rate: a unicycle's top turn rate, rad/s.
        robot_radius: each robot's radius, m (0: points). With a radius > 0 the infos count
            ``collisions`` (pairs closer than the sum of radii) and the ``min_separation``.
        safety: ``"none"``, or ``"barrier"``: a control-barrier-function filter changes the
            commands as little as possible so that robots stay ``2·robot_radius`` apart
            (:mod:`tocc_env.safety`; needs ``robot_radius`` > 0).
        sensing_radius: a robot knows ψ only within this distance, m (``None``: everywhere).
        comm_radius: a robot hears only the robots within this distance, m (``None``: all).
            Either range makes the observations range-limited (:mod:`tocc_env.sensing`); the
            metric stays the true H_t.
        failures: ``(time, robot)`` pairs: robot ``robot`` fails at ``time`` s (stops for good,
            leaves the partition and the agent set).
        failure_rate: each robot also fails at a random time, a Poisson rate per second.
        area: the outer boundary of the free space, (x, y) vertices of a simple polygon inside
            Q, possibly non-convex (``None``: the square Q itself, which it then reads back as).
        obstacles: polygons robots cannot enter, each a tuple of (x, y) vertices (the holes of
            the free space; they may reach past the area). With obstacles or a non-convex area
            arrival times are free-space shortest paths over the speed (:mod:`tocc_env.geodesic`),
            ψ is zero outside free space, and robots slide along the walls they are pushed into.
        allow_disconnected: accept obstacles that cut the free space into pieces no robot can
            cross between (risk in a piece without robots is then nobody's and not counted).
        risk_zones: ``(weight, polygon)`` pairs: static risk, ψ gains ``weight`` inside each
            polygon (a map's risk layer).
        risk_raster: a static risk image over Q, rows of non-negative values from y = 0 up
            (row 0 at the bottom, column 0 at x = 0), added to ψ at each grid cell centre from
            the pixel that holds it (``None``: none).
    """

    speeds: tuple[float, ...]
    name: str = "custom"
    side: float = 100.0
    initial_positions: tuple[tuple[float, float], ...] | None = None
    base_risk: float = 0.1
    objects: tuple[RiskObject, ...] = ()
    disturbance: float = 0.0
    disturbance_frequency: float = 1.0
    rho: float = 1.2
    dt: float = 0.01
    frame_skip: int = 1
    horizon: float = 60.0
    resolution: int = 100
    saturate: bool = True
    accident_rate: float = 0.0
    dwell_time: float = 5.0
    dispatch_in_partition: bool = False
    dynamics: str = "single_integrator"
    max_turn_rate: float = DEFAULT_MAX_TURN_RATE
    robot_radius: float = 0.0
    safety: str = "none"
    sensing_radius: float | None = None
    comm_radius: float | None = None
    failures: tuple[tuple[float, int], ...] = ()
    failure_rate: float = 0.0
    area: tuple[tuple[float, float], ...] | None = None
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    allow_disconnected: bool = False
    risk_zones: tuple[tuple[float, tuple[tuple[float, float], ...]], ...] = ()
    risk_raster: tuple[tuple[float, ...], ...] | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str):
            raise TypeError(f"scenario name must be a string, got {self.name!r}")
        set_(self, "side", positive_float(self.side, "side"))
        if isinstance(self.speeds, (str, bytes)) or not hasattr(self.speeds, "__iter__"):
            raise TypeError(f"speeds must be a sequence of numbers (m/s), got {self.speeds!r}")
        speeds = tuple(positive_float(v, f"speeds[{i}]") for i, v in enumerate(self.speeds))
        if not speeds:
            raise ValueError("speeds must list at least one robot")
        set_(self, "speeds", speeds)
        if self.initial_positions is not None:
            pos = tuple(point(p, f"initial_positions[{i}]") for i, p in enumerate(self.initial_positions))
            if len(pos) != len(speeds):
                raise ValueError(f"initial_positions has {len(pos)} entries but there are "
                                 f"{len(speeds)} robots (one per entry of speeds)")
            for i, (x, y) in enumerate(pos):
                if not (0.0 <= x <= self.side and 0.0 <= y <= self.side):
                    raise ValueError(f"initial_positions[{i}] = ({x}, {y}) is outside Q = [0, {self.side}]²")
            set_(self, "initial_positions", pos)
        set_(self, "base_risk", finite_float(self.base_risk, "base_risk", minimum=0.0))
        objs = tuple(RiskObject.from_dict(o) if isinstance(o, dict) else o for o in self.objects)
        for i, o in enumerate(objs):
            if not isinstance(o, RiskObject):
                raise TypeError(f"objects[{i}] must be a RiskObject or a dict, got {o!r}")
        set_(self, "objects", objs)
        set_(self, "disturbance", finite_float(self.disturbance, "disturbance", minimum=0.0))
        set_(self, "disturbance_frequency",
             finite_float(self.disturbance_frequency, "disturbance_frequency"))
        set_(self, "rho", positive_float(self.rho, "rho"))
        set_(self, "dt", positive_float(self.dt, "dt"))
        set_(self, "frame_skip", positive_int(self.frame_skip, "frame_skip"))
        set_(self, "horizon", positive_float(self.horizon, "horizon"))
        set_(self, "resolution", positive_int(self.resolution, "resolution", minimum=2))
        for flag in ("saturate", "dispatch_in_partition"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                raise TypeError(f"{flag} must be a bool, got {getattr(self, flag)!r}")
            set_(self, flag, bool(getattr(self, flag)))
        set_(self, "accident_rate", finite_float(self.accident_rate, "accident_rate", minimum=0.0))
        set_(self, "dwell_time", finite_float(self.dwell_time, "dwell_time", minimum=0.0))
        if self.accident_rate > 0 and self.disturbance >= min(self.speeds):
            raise ValueError(f"accident_rate > 0 needs every robot faster than the disturbance "
                             f"(|d| = {self.disturbance} m/s), or a dispatched robot could not be "
                             f"sure to reach its accident; the slowest top speed is "
                             f"{min(self.speeds)} m/s: lower disturbance or raise speeds")
        self._check_robots()
        self._check_world()
        steps = self.horizon / self.step_period
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps) or round(steps) < 1:
            raise ValueError(f"horizon ({self.horizon} s) must be a positive whole number of env steps "
                             f"of dt·frame_skip = {self.step_period} s")

    def _check_robots(self) -> None:
        """The fields of real robots: dynamics, size and safety, ranges, failures."""
        set_ = object.__setattr__
        choose(self.dynamics, DYNAMICS, "dynamics")
        set_(self, "max_turn_rate", positive_float(self.max_turn_rate, "max_turn_rate"))
        if self.dynamics == "unicycle":
            if not self.saturate:
                raise ValueError("dynamics='unicycle' needs saturate=True: its actions are "
                                 "fractions of the top speed and turn rate, in [-1, 1]")
            if self.accident_rate > 0:
                raise ValueError("dynamics='unicycle' does not take accidents yet (accident_rate "
                                 "must be 0): dispatch flies robots as single integrators")
        set_(self, "robot_radius", finite_float(self.robot_radius, "robot_radius", minimum=0.0))
        choose(self.safety, SAFETY, "safety")
        if self.safety == "barrier" and self.robot_radius <= 0:
            raise ValueError("safety='barrier' keeps robots 2·robot_radius apart: set "
                             "robot_radius > 0 (m)")
        for name in ("sensing_radius", "comm_radius"):
            value = getattr(self, name)
            if value is not None:
                set_(self, name, positive_float(value, name))
        if isinstance(self.failures, (str, bytes)) or not hasattr(self.failures, "__iter__"):
            raise TypeError(f"failures must be a sequence of (time, robot) pairs, got "
                            f"{self.failures!r}")
        events, seen = [], set()
        for k, pair in enumerate(self.failures):
            where = f"failures[{k}]"
            if isinstance(pair, (str, bytes)) or not hasattr(pair, "__len__") or len(pair) != 2:
                raise ValueError(f"{where} must be a pair (time s, robot index), got {pair!r}")
            t = positive_float(pair[0], f"{where} time")
            robot = positive_int(pair[1], f"{where} robot", minimum=0)
            if robot >= self.n_robots:
                raise ValueError(f"{where} names robot {robot}, but the robots are 0 … "
                                 f"{self.n_robots - 1}")
            if robot in seen:
                raise ValueError(f"{where}: robot {robot} is listed to fail twice")
            seen.add(robot)
            events.append((t, robot))
        set_(self, "failures", tuple(events))
        set_(self, "failure_rate", finite_float(self.failure_rate, "failure_rate", minimum=0.0))

    def _check_world(self) -> None:
        """The area, the obstacles, and start positions in free space."""
        set_ = object.__setattr__
        set_(self, "area", square(self.side) if self.area is None else polygon(self.area, "area"))
        if isinstance(self.obstacles, (str, bytes)) or not hasattr(self.obstacles, "__iter__"):
            raise TypeError(f"obstacles must be a sequence of polygons, got {self.obstacles!r}")
        set_(self, "obstacles", tuple(polygon(o, f"obstacles[{k}]")
                                      for k, o in enumerate(self.obstacles)))
        if not isinstance(self.allow_disconnected, (bool, np.bool_)):
            raise TypeError(f"allow_disconnected must be a bool, got {self.allow_disconnected!r}")
        set_(self, "allow_disconnected", bool(self.allow_disconnected))
        self._check_risk_layers()
        if not self.geodesic:
            return
        check_world(self.side, self.area, self.obstacles, self.allow_disconnected)
        if self.range_limited:
            raise ValueError("sensing_radius and comm_radius do not take obstacles yet: the "
                             "range-limited cells are Euclidean (leave both None with obstacles "
                             "or a non-convex area)")
        if self.initial_positions is not None:
            for i, p in enumerate(self.initial_positions):
                where = self.where_blocked(p)
                if where:
                    raise ValueError(f"initial_positions[{i}] = {p} is {where}: robots start in "
                                     f"free space")

    def _check_risk_layers(self) -> None:
        set_ = object.__setattr__
        if isinstance(self.risk_zones, (str, bytes)) or not hasattr(self.risk_zones, "__iter__"):
            raise TypeError(f"risk_zones must be a sequence of (weight, polygon) pairs, got "
                            f"{self.risk_zones!r}")
        zones = []
        for k, zone in enumerate(self.risk_zones):
            if isinstance(zone, (str, bytes)) or not hasattr(zone, "__len__") or len(zone) != 2:
                raise ValueError(f"risk_zones[{k}] must be a pair (weight, polygon), got {zone!r}")
            zones.append((finite_float(zone[0], f"risk_zones[{k}] weight", minimum=0.0),
                          polygon(zone[1], f"risk_zones[{k}] polygon")))
        set_(self, "risk_zones", tuple(zones))
        if self.risk_raster is not None:
            try:
                raster = np.asarray(self.risk_raster, dtype=float)
            except (TypeError, ValueError):
                raise TypeError("risk_raster must be rows of numbers of equal length") from None
            if raster.ndim != 2 or min(raster.shape) < 1:
                raise ValueError(f"risk_raster must be a 2-D grid of values (rows of equal "
                                 f"length), got shape {raster.shape}")
            if not (np.isfinite(raster) & (raster >= 0)).all():
                raise ValueError("risk_raster must be finite and non-negative")
            set_(self, "risk_raster", tuple(tuple(float(v) for v in row) for row in raster))

    @property
    def static_risk(self) -> bool:
        """Whether ψ has a static layer (``risk_zones`` or ``risk_raster``)."""
        return bool(self.risk_zones) or self.risk_raster is not None

    def where_blocked(self, p: tuple[float, float] | np.ndarray) -> str:
        """Why point ``p`` is not in free space (``"inside obstacles[k]"``, ``"outside the
        area"``), or ``""`` where it is free."""
        from shapely import Point, Polygon
        q = Point(float(p[0]), float(p[1]))
        if not Polygon(self.area).intersects(q):
            return "outside the area"
        for k, o in enumerate(self.obstacles):
            if Polygon(o).contains(q):
                return f"inside obstacles[{k}]"
        return ""

    @property
    def geodesic(self) -> bool:
        """Whether arrival times are free-space shortest paths: obstacles, or an area other
        than the square Q."""
        return bool(self.obstacles) or self.area != square(self.side)

    @property
    def free_space(self):
        """The :class:`~tocc_env.geometry.FreeSpace` of the area and obstacles (shared)."""
        return free_space(self.side, self.area, self.obstacles, self.resolution)

    @property
    def range_limited(self) -> bool:
        """Whether observations are range-limited (a finite sensing or communication radius)."""
        return self.sensing_radius is not None or self.comm_radius is not None

    @property
    def may_fail(self) -> bool:
        """Whether robots can fail in an episode (listed ``failures`` or a ``failure_rate``)."""
        return bool(self.failures) or self.failure_rate > 0

    # ---- derived quantities -------------------------------------------------------------------
    @property
    def n_robots(self) -> int:
        return len(self.speeds)

    @property
    def step_period(self) -> float:
        """Duration of one env step, dt·frame_skip, s."""
        return self.dt * self.frame_skip

    @property
    def max_steps(self) -> int:
        """Env steps per episode."""
        return round(self.horizon / self.step_period)

    @property
    def speeds_array(self) -> np.ndarray:
        return np.array(self.speeds, dtype=float)

    @property
    def risk(self):
        """The scenario's :class:`~tocc_env.risk.RiskField` (built once), with its static risk
        layers and, in a geodesic world, zero outside the free space."""
        if "risk" not in self._cache:
            from tocc_env.risk import RiskField
            self._cache["risk"] = RiskField(
                self.side, self.resolution, self.base_risk, self.objects, zones=self.risk_zones,
                raster=self.risk_raster, free=self.free_space if self.geodesic else None)
        return self._cache["risk"]

    def disturbance_at(self, t: float) -> np.ndarray:
        """d(t), the same for every robot, m/s."""
        w = self.disturbance_frequency
        return self.disturbance * np.array([math.sin(w * t), math.cos(w * t)])

    def disturbance_displacement(self, t: float, duration: float) -> np.ndarray:
        """∫_t^{t+duration} d(τ) dτ in closed form (exact zero-order-hold integration)."""
        a, w = self.disturbance, self.disturbance_frequency
        if a == 0.0:
            return np.zeros(2)
        if w == 0.0:
            return a * duration * np.array([0.0, 1.0])
        k = a / w   # scaled as floats: the same bits as scaling the array, without a ufunc call
        return np.array([k * (math.cos(w * t) - math.cos(w * (t + duration))),
                         k * (math.sin(w * (t + duration)) - math.sin(w * t))])

    # ---- construction -------------------------------------------------------------------------
    def replace(self, **changes: Any) -> Scenario:
        """A validated copy with ``changes`` applied (unknown field names raise ``ValueError``)."""
        check_keys(changes, field_names(), "scenario")
        if "side" in changes and "area" not in changes and self.area == square(self.side):
            changes["area"] = None   # the default area is the square, whatever its side
        return _dc_replace(self, **changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        if not isinstance(data, dict):
            raise TypeError(f"a scenario dict is expected, got {type(data).__name__}")
        check_keys(data, field_names(), "scenario")
        if "speeds" not in data:
            raise ValueError("scenario needs 'speeds' (one top speed per robot, m/s)")
        body = dict(data)
        body["objects"] = tuple(RiskObject.from_dict(o) for o in body.get("objects", ()))
        if body.get("failures") is not None:
            body["failures"] = tuple(tuple(p) for p in body["failures"])
        if body.get("initial_positions") is not None:
            body["initial_positions"] = tuple(tuple(p) for p in body["initial_positions"])
        if body.get("area") is not None:
            body["area"] = tuple(tuple(p) for p in body["area"])
        if body.get("obstacles") is not None:
            body["obstacles"] = tuple(tuple(tuple(p) for p in o) for o in body["obstacles"])
        if body.get("risk_zones") is not None:
            body["risk_zones"] = tuple((z[0], tuple(tuple(p) for p in z[1]))
                                       for z in body["risk_zones"])
        if body.get("risk_raster") is not None:
            body["risk_raster"] = tuple(tuple(row) for row in body["risk_raster"])
        return cls(**body)

    @classmethod
    def from_toml(cls, path: str | FilePath) -> Scenario:
        """Read a scenario from a TOML file (top-level keys are the fields; objects as ``[[objects]]``)."""
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover
            import tomli as tomllib
        with open(path, "rb") as fh:
            return cls.from_dict(tomllib.load(fh))

    @classmethod
    def from_geojson(cls, path: str | FilePath, **changes: Any) -> Scenario:
        """Read a map from a GeoJSON FeatureCollection: features of role ``"area"``,
        ``"obstacle"`` and ``"risk"``, other fields in its ``"tocc"`` member; ``changes``
        replace fields (the format: :mod:`tocc_env.maps`)."""
        from tocc_env.maps import from_geojson
        return from_geojson(path, **changes)

    @classmethod
    def from_image(cls, path: str | FilePath, side: float = 100.0,
                   risk: str | FilePath | None = None, threshold: float = 0.5,
                   **changes: Any) -> Scenario:
        """Read a map from an occupancy image (dark pixels, value/255 < ``threshold``, are
        obstacles; the longer edge is ``side`` m), with an optional greyscale ``risk`` image as
        ``risk_raster``; keywords ``risk_scale``, ``simplify`` and scenario fields as in
        :func:`tocc_env.maps.from_image`."""
        from tocc_env.maps import from_image
        return from_image(path, side, risk, threshold, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON-safe) that ``from_dict`` reads back to an equal scenario."""
        out: dict[str, Any] = {}
        for f in fields(Scenario):
            if not f.init:
                continue
            name, value = f.name, getattr(self, f.name)
            if (value is None or (name in _OMITTED_AT_DEFAULT and value == f.default)
                    or (name == "area" and value == square(self.side))):
                # The robot fields at their default are left out: the plain data of a scenario
                # from before they existed stays the same, and so do keys hashed from it.
                continue
            if name == "objects":
                value = [o.to_dict() for o in value]
            elif name == "speeds":
                value = list(value)
            elif name in ("initial_positions", "failures", "area"):
                value = [list(p) for p in value]
            elif name == "obstacles":
                value = [[list(p) for p in o] for o in value]
            elif name == "risk_zones":
                value = [[w, [list(p) for p in poly]] for w, poly in value]
            elif name == "risk_raster":
                value = [list(row) for row in value]
            out[name] = value
        return out


def agent_names(n: int) -> list[str]:
    """The agents of an N-robot team, ``robot_0`` … ``robot_{N-1}`` (the envs' agent ids)."""
    return [f"robot_{i}" for i in range(n)]


# Fields added after the first release, which to_dict() leaves out at their default
# (sensing_radius, comm_radius and risk_raster default to None, the area to the square).
_OMITTED_AT_DEFAULT = ("dynamics", "max_turn_rate", "robot_radius", "safety", "failures",
                       "failure_rate", "obstacles", "allow_disconnected", "risk_zones")


def field_names() -> list[str]:
    return [f.name for f in fields(Scenario) if f.init]

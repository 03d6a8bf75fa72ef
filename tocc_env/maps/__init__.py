"""Maps: scenarios read from GeoJSON files and occupancy images, and the packaged example maps.

GeoJSON (:func:`from_geojson`)
------------------------------
A map is a GeoJSON ``FeatureCollection`` whose coordinates are metres in Q = [0, side]² (x to
the east, y to the north; no projection is applied, a ``crs`` member is ignored). Each feature
says what it is by its property ``"role"``:

``"area"`` (a ``Polygon``, at most one)
    The outer boundary of the free space (``Scenario.area``). Its holes, if any, become
    obstacles. Without an area feature the area is the square Q.
``"obstacle"`` (``Polygon`` or ``MultiPolygon``)
    Polygons robots cannot enter (``Scenario.obstacles``; each part of a MultiPolygon is one
    obstacle). Obstacle polygons may not have holes (free space enclosed by an obstacle).
``"risk"`` (the risk layer)
    * ``Point`` / ``MultiPoint`` with properties ``"weight"`` (the amplitude A) and ``"sigma"``
      (the width σ, m): static Gaussian risk objects, ``RiskObject(weight, sigma,
      LinearPath(point, (0, 0)))``, appended to the scenario's ``objects``;
    * ``Polygon`` / ``MultiPolygon`` with property ``"weight"``: ``risk_zones``, ψ gains the
      weight inside the polygon.

Other feature properties (``"name"``, ``"description"``, …) are ignored. Polygon rings are
closed as GeoJSON writes them (the last position repeats the first) or not; a third
coordinate (altitude) is dropped.

Scenario fields other than the geometry (``speeds``, ``name``, ``side``, ``base_risk``,
``objects`` as dicts in the TOML/dict form, ``dt``, ``horizon``, …) come from a foreign member
``"tocc"`` of the collection (a dict), or from the collection's ``"properties"`` (both may be
given; ``"tocc"`` wins on a key in both). Unknown keys there are refused with the closest field
name. The file's geometry adds to what these fields hold: obstacles are the ``tocc`` obstacles,
then the area's holes, then the obstacle features in file order; ``objects`` the ``tocc``
objects, then the risk points; ``risk_zones`` the ``tocc`` zones, then the risk polygons.
Keyword ``changes`` replace whole fields after that (``from_geojson(p, obstacles=())`` drops
every obstacle). Where neither the file nor ``changes`` give them, ``speeds`` are the paper's
(8, 10, 12, 9) m/s and ``name`` is the file's stem. Example::

    {"type": "FeatureCollection",
     "tocc": {"name": "yard", "speeds": [8, 10], "base_risk": 0.1},
     "features": [
       {"type": "Feature", "properties": {"role": "obstacle"},
        "geometry": {"type": "Polygon",
                     "coordinates": [[[40, 40], [60, 40], [60, 45], [40, 45], [40, 40]]]}},
       {"type": "Feature", "properties": {"role": "risk", "weight": 3, "sigma": 5},
        "geometry": {"type": "Point", "coordinates": [20, 80]}}]}

:func:`to_geojson` writes a scenario in this form (the area, obstacles and risk zones as
features, every other field in ``"tocc"``), and :func:`from_geojson` reads it back equal.

Occupancy images (:func:`from_image`)
-------------------------------------
A PNG (or any image PIL reads) of mode ``"1"`` or ``"L"`` (``"RGB"`` is accepted and converted
to ``"L"`` explicitly, with PIL's ITU-R 601-2 luma; any other mode, e.g. ``"RGBA"``, ``"P"``,
``"I;16"``, is refused). A pixel is occupied where value/255 < ``threshold``: dark is obstacle,
light is free. Pixels are square, ``side`` / (the longer edge in pixels) metres wide; image row 0
is the top (y = height), column 0 is x = 0, and the image's rectangle (from the origin) is the
area. The occupied pixels are merged into polygons (the union of pixel boxes), simplified with a
tolerance of ``simplify`` pixels (default 1: a digital straight edge, a staircase, becomes one
segment, while a rectangle is kept exactly), and an occupied region with free space inside is
cut into pieces without holes. ``risk`` is an optional greyscale (mode ``"L"``) PNG of the same
aspect (any size): ``risk_raster`` = value/255 · ``risk_scale``, rows flipped so that row 0 is
y = 0 (a non-square map's raster is padded with zeros to cover Q).

Packaged maps
-------------
``warehouse`` (10 racks in two rows), ``campus`` (buildings), ``harbour`` (a bay: the coastline is
the area, with piers, a breakwater and an island); :func:`load` reads one, :func:`map_path` gives
its file. They are the presets :func:`tocc_env.scenarios.warehouse` etc.
"""

from __future__ import annotations

import difflib
import json
import os
from collections.abc import Mapping
from importlib import resources
from pathlib import Path as FilePath
from typing import TYPE_CHECKING, Any

import numpy as np

from tocc_env._validation import check_keys, finite_float, positive_float
from tocc_env.geometry import square
from tocc_env.paths import LinearPath
from tocc_env.risk import RiskObject

if TYPE_CHECKING:   # scenario.py imports this module: the class is imported where used
    from tocc_env.scenario import Scenario

__all__ = ["MAPS", "ROLES", "free_fraction", "from_geojson", "from_image", "load", "map_path",
           "occupied_polygons", "to_geojson", "vertex_count"]

MAPS = ("warehouse", "campus", "harbour")
ROLES: dict[str, tuple[str, ...]] = {
    "area": ("Polygon",),
    "obstacle": ("Polygon", "MultiPolygon"),
    "risk": ("Point", "MultiPoint", "Polygon", "MultiPolygon"),
}
IMAGE_MODES = ("1", "L", "RGB")
RISK_IMAGE_MODES = ("L",)
# The paper's team, where a map gives no speeds.
DEFAULT_SPEEDS = (8.0, 10.0, 12.0, 9.0)


# ---- GeoJSON ------------------------------------------------------------------------------------
def from_geojson(source: str | os.PathLike | Mapping[str, Any], **changes: Any) -> Scenario:
    """The :class:`~tocc_env.scenario.Scenario` of a GeoJSON map (see the module docstring).

    Args:
        source: a file path, or the already parsed collection (a dict).
        changes: scenario fields that replace the file's.

    Raises:
        ValueError: invalid JSON (with the file and position), not a FeatureCollection, a
            feature of an unknown role or of a geometry its role does not allow, a risk feature
            without a weight, unknown scenario keys, or whatever the scenario refuses; each
            message starts with the file and, for a feature, its index (``features[3]``).
        TypeError: a member of the wrong JSON type (``features`` not a list, …).
    """
    from tocc_env.scenario import field_names

    data, where = _read_json(source)
    if not isinstance(data, Mapping) or data.get("type") != "FeatureCollection":
        got = data.get("type") if isinstance(data, Mapping) else type(data).__name__
        raise ValueError(f"{where}: a GeoJSON FeatureCollection is expected (an object with "
                         f"\"type\": \"FeatureCollection\" and \"features\"), got {got!r}")
    body = _collection_fields(data, where, field_names())
    features = data.get("features")
    if not isinstance(features, list):
        raise TypeError(f"{where}: 'features' must be a list of GeoJSON features, got "
                        f"{type(features).__name__}")
    area = None
    given = list(body.get("obstacles", ()))
    holes: list = []
    obstacles: list = []
    objects = list(body.get("objects", ()))
    zones = list(body.get("risk_zones", ()))
    for k, feature in enumerate(features):
        name = f"{where}: features[{k}]"
        role, kind, coords, props = _feature(feature, name)
        if role == "area":
            if area is not None:
                raise ValueError(f"{name}: a second 'area' feature; a map has one outer boundary")
            if "area" in body:
                raise ValueError(f"{name}: the area is given both as a feature and in the "
                                 f"collection's scenario fields; give it once")
            rings = _polygon_rings(coords, f"{name} (role 'area')")
            area = rings[0]
            holes += rings[1:]
        elif role == "obstacle":
            obstacles += _solid_polygons(kind, coords, name, "obstacle")
        elif kind in ("Point", "MultiPoint"):
            weight = _weight(props, name)
            if "sigma" not in props:
                raise ValueError(f"{name}: a risk {kind} needs the property 'sigma' (the width "
                                 f"of its Gaussian, m) as well as 'weight'")
            sigma = positive_float(props["sigma"], f"{name} property 'sigma'")
            for p in ([coords] if kind == "Point" else _list(coords, f"{name} coordinates")):
                xy = _position(p, f"{name} coordinates")
                objects.append(RiskObject(weight, sigma, LinearPath(xy, (0.0, 0.0))))
        else:
            weight = _weight(props, name)
            zones += [(weight, poly) for poly in _solid_polygons(kind, coords, name, "risk zone")]
    if area is not None:
        body["area"] = area
    body.update(obstacles=tuple(given + holes + obstacles), objects=tuple(objects),
                risk_zones=tuple(zones))
    return _build(body, changes, _stem(source), where)


def to_geojson(scenario, path: str | os.PathLike | None = None) -> dict[str, Any]:
    """``scenario`` as a GeoJSON FeatureCollection (a dict) that :func:`from_geojson` reads
    back equal; written to ``path`` as well when one is given."""
    tocc = scenario.to_dict()
    for key in ("area", "obstacles", "risk_zones"):
        tocc.pop(key, None)
    features = []
    if scenario.area != square(scenario.side):
        features.append(_polygon_feature("area", scenario.area))
    features += [_polygon_feature("obstacle", o) for o in scenario.obstacles]
    features += [_polygon_feature("risk", poly, weight=w) for w, poly in scenario.risk_zones]
    out = {"type": "FeatureCollection", "tocc": tocc, "features": features}
    if path is not None:
        FilePath(path).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return out


def _polygon_feature(role: str, vertices, **props: Any) -> dict[str, Any]:
    ring = [list(p) for p in vertices]
    return {"type": "Feature", "properties": {"role": role, **props},
            "geometry": {"type": "Polygon", "coordinates": [ring + [ring[0]]]}}


def _read_json(source) -> tuple[Any, str]:
    if isinstance(source, Mapping):
        return source, "GeoJSON map"
    if not isinstance(source, (str, os.PathLike)) and not hasattr(source, "read_text"):
        raise TypeError(f"a GeoJSON map is a file path or a dict, got {type(source).__name__}")
    where = str(source)
    try:
        text = source.read_text(encoding="utf-8") if hasattr(source, "read_text") else \
            FilePath(source).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"GeoJSON map {where} does not exist") from None
    try:
        return json.loads(text), where
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where} is not valid JSON: {exc.msg} at line {exc.lineno} column "
                         f"{exc.colno} (character {exc.pos})") from None


def _stem(source) -> str:
    if isinstance(source, Mapping):
        return "custom"
    return FilePath(str(source)).name.split(".")[0] or "custom"


def _collection_fields(data: Mapping[str, Any], where: str, names: list[str]) -> dict[str, Any]:
    body: dict[str, Any] = {}
    for member in ("properties", "tocc"):
        value = data.get(member)
        if value is None:
            continue
        if not isinstance(value, Mapping):
            raise TypeError(f"{where}: the collection's {member!r} must be an object of "
                            f"scenario fields, got {type(value).__name__}")
        try:
            check_keys(value, names, "scenario")
        except ValueError as exc:
            raise ValueError(f"{where}: the collection's {member!r}: {exc}") from None
        body.update(value)
    return body


def _feature(feature: Any, name: str) -> tuple[str, str, Any, Mapping[str, Any]]:
    if not isinstance(feature, Mapping) or feature.get("type") != "Feature":
        got = feature.get("type") if isinstance(feature, Mapping) else type(feature).__name__
        raise ValueError(f"{name} must be a GeoJSON Feature, got {got!r}")
    props = feature.get("properties") or {}
    if not isinstance(props, Mapping):
        raise TypeError(f"{name}: 'properties' must be an object, got {type(props).__name__}")
    if "role" not in props:
        raise ValueError(f"{name} has no property 'role'; allowed roles: {list(ROLES)}")
    role = props["role"]
    if role not in ROLES:
        close = difflib.get_close_matches(str(role), list(ROLES), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"{name}: unknown role {role!r}{hint}; allowed roles: {list(ROLES)}")
    geometry = feature.get("geometry")
    if not isinstance(geometry, Mapping) or "type" not in geometry:
        raise ValueError(f"{name} (role {role!r}) has no geometry; allowed: "
                         f"{', '.join(ROLES[role])}")
    kind = geometry["type"]
    if kind not in ROLES[role]:
        raise ValueError(f"{name}: {kind} is not allowed for role {role!r}; allowed: "
                         f"{', '.join(ROLES[role])}")
    if "coordinates" not in geometry:
        raise ValueError(f"{name}: the {kind} has no 'coordinates'")
    return role, kind, geometry["coordinates"], props


def _weight(props: Mapping[str, Any], name: str) -> float:
    if "weight" not in props:
        close = difflib.get_close_matches("weight", [str(k) for k in props], n=1)
        hint = f" (is {close[0]!r} meant to be it?)" if close else ""
        raise ValueError(f"{name}: a risk feature needs the property 'weight' (its risk "
                         f"amplitude){hint}")
    return finite_float(props["weight"], f"{name} property 'weight'", minimum=0.0)


def _list(value: Any, name: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{name} must be a list, got {value!r}")
    return list(value)


def _position(value: Any, name: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) not in (2, 3):
        raise ValueError(f"{name}: a position must be [x, y] (metres), got {value!r}")
    return (finite_float(value[0], f"{name} x"), finite_float(value[1], f"{name} y"))


def _polygon_rings(coords: Any, name: str) -> list[tuple[tuple[float, float], ...]]:
    rings = _list(coords, f"{name} coordinates")
    if not rings:
        raise ValueError(f"{name}: a Polygon needs at least its outer ring")
    return [tuple(_position(p, f"{name} ring {r}") for p in _list(ring, f"{name} ring {r}"))
            for r, ring in enumerate(rings)]


def _solid_polygons(kind: str, coords: Any, name: str, what: str) -> list:
    parts = [coords] if kind == "Polygon" else _list(coords, f"{name} coordinates")
    out = []
    for j, part in enumerate(parts):
        label = name if kind == "Polygon" else f"{name} polygon {j}"
        rings = _polygon_rings(part, label)
        if len(rings) > 1:
            raise ValueError(f"{label}: a {what} polygon may not have holes (it has "
                             f"{len(rings) - 1}); give the free space inside it as its own area "
                             f"or split the {what}")
        out.append(rings[0])
    return out


def _build(body: dict[str, Any], changes: dict[str, Any], name: str, where: Any) -> Scenario:
    """The scenario of a map's fields with ``changes`` over them (the paper's speeds and the
    file's name where neither gives them); an error names ``where`` it came from."""
    from tocc_env.scenario import Scenario, field_names  # here: scenario.py imports this module
    check_keys(changes, field_names(), "scenario")
    body.update(changes)
    body.setdefault("speeds", DEFAULT_SPEEDS)
    body.setdefault("name", name)
    try:
        return Scenario(**_as_tuples(body))
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"{where}: {exc}") from None


def _as_tuples(body: dict[str, Any]) -> dict[str, Any]:
    """The dict form's lists as the tuples a scenario holds (so that it compares equal)."""
    out = dict(body)
    for key in ("initial_positions", "failures", "area"):
        if out.get(key) is not None and not isinstance(out[key], str):
            out[key] = tuple(tuple(p) for p in out[key])
    if out.get("obstacles") is not None and not isinstance(out["obstacles"], str):
        out["obstacles"] = tuple(tuple(tuple(p) for p in o) for o in out["obstacles"])
    if out.get("risk_zones") is not None and not isinstance(out["risk_zones"], str):
        out["risk_zones"] = tuple((z[0], tuple(tuple(p) for p in z[1])) for z in out["risk_zones"])
    if out.get("risk_raster") is not None and not isinstance(out["risk_raster"], str):
        out["risk_raster"] = tuple(tuple(row) for row in out["risk_raster"])
    if out.get("objects") is not None and not isinstance(out["objects"], str):
        out["objects"] = tuple(RiskObject.from_dict(o) if isinstance(o, Mapping) else o
                               for o in out["objects"])
    return out


# ---- images -------------------------------------------------------------------------------------
def from_image(path: str | os.PathLike, side: float = 100.0, risk: str | os.PathLike | None = None,
               threshold: float = 0.5, *, risk_scale: float = 1.0, simplify: float = 1.0,
               **changes: Any) -> Scenario:
    """The :class:`~tocc_env.scenario.Scenario` of an occupancy image (see the module docstring).

    Args:
        path: the occupancy image (mode ``"1"``, ``"L"``, or ``"RGB"`` converted to ``"L"``).
        side: the length of the image's longer edge, m (the side of Q).
        risk: an optional greyscale (``"L"``) risk image of the same aspect.
        threshold: a pixel is occupied where value/255 < threshold (in [0, 1]).
        risk_scale: ``risk_raster`` = risk value/255 · risk_scale.
        simplify: the polygons' simplification tolerance, pixels (0: the exact pixel outline).
        changes: other scenario fields (speeds default to the paper's, name to the file's stem).
    """
    side = positive_float(side, "side")
    threshold = finite_float(threshold, "threshold", minimum=0.0)
    if threshold > 1.0:
        raise ValueError(f"threshold is a fraction of white in [0, 1], got {threshold}")
    risk_scale = finite_float(risk_scale, "risk_scale", minimum=0.0)
    simplify = finite_float(simplify, "simplify", minimum=0.0)
    pixels = _grey(path, IMAGE_MODES, "occupancy image")
    h, w = pixels.shape
    px = side / max(h, w)
    occupied = pixels / 255.0 < threshold
    x1, y1 = (side if w >= h else w * px), (side if h >= w else h * px)   # the longer: exact
    body: dict[str, Any] = {"side": side,
                            "area": ((0.0, 0.0), (x1, 0.0), (x1, y1), (0.0, y1)),
                            "obstacles": occupied_polygons(occupied, px, simplify * px)}
    if risk is not None:
        body["risk_raster"] = _risk_raster(risk, (h, w), risk_scale)
    return _build(body, changes, _stem(path), path)


def _grey(path, modes: tuple[str, ...], what: str) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as img:
        if img.mode not in modes:
            raise ValueError(f"{what} {path} has mode {img.mode!r}; allowed modes: "
                             f"{', '.join(repr(m) for m in modes)} (convert it first, e.g. "
                             f"Image.open(p).convert('L').save(q))")
        return np.asarray(img.convert("L"), dtype=np.uint8)


def _risk_raster(path, shape: tuple[int, int], scale: float) -> tuple[tuple[float, ...], ...]:
    values = _grey(path, RISK_IMAGE_MODES, "risk image")
    rh, rw = values.shape
    h, w = shape
    if rh * w != rw * h:
        raise ValueError(f"risk image {path} is {rw}×{rh} pixels, not of the occupancy image's "
                         f"aspect ({w}×{h}): both must cover the same rectangle")
    raster = np.flipud(values).astype(float) / 255.0 * scale   # row 0 at y = 0
    n = max(rh, rw)
    if (rh, rw) != (n, n):  # cover Q: zeros above a wide map, right of a tall one
        full = np.zeros((n, n))
        full[:rh, :rw] = raster
        raster = full
    return tuple(tuple(float(v) for v in row) for row in raster)


def occupied_polygons(occupied: np.ndarray, px: float, tolerance: float = 0.0
                      ) -> tuple[tuple[tuple[float, float], ...], ...]:
    """The occupied pixels of a boolean image (row 0 at the top) as simple polygons (x, y) in
    metres with pixels ``px`` wide: the union of the pixel boxes, simplified with ``tolerance``
    metres (topology kept), each region with holes cut into pieces without them."""
    from shapely.geometry import MultiPolygon, Polygon, box
    from shapely.ops import unary_union

    occupied = np.asarray(occupied, dtype=bool)
    h = occupied.shape[0]
    boxes = [box(c0 * px, (h - r1) * px, c1 * px, (h - r0) * px)
             for r0, r1, c0, c1 in _rectangles(occupied)]
    if not boxes:
        return ()
    shape = unary_union(boxes)
    if tolerance > 0:
        shape = shape.simplify(tolerance, preserve_topology=True)
    parts = list(shape.geoms) if isinstance(shape, MultiPolygon) else [shape]
    out = []
    for part in parts:
        for piece in _without_holes(part):
            if isinstance(piece, Polygon) and not piece.is_empty and piece.area > 0:
                piece = piece.simplify(0.0)   # drops collinear vertices a cut may leave
                out.append(tuple((float(x), float(y)) for x, y in piece.exterior.coords[:-1]))
    # A stable order: by the lowest, then leftmost vertex.
    out.sort(key=lambda poly: min((y, x) for x, y in poly))
    return tuple(out)


def _rectangles(occupied: np.ndarray) -> list[tuple[int, int, int, int]]:
    """(row0, row1, col0, col1) rectangles covering the True pixels: each row's runs, a run
    carried down while the next row has the same run."""
    out, open_ = [], {}
    h = occupied.shape[0]
    for r in range(h + 1):
        runs = set()
        if r < h:
            row = np.concatenate([[False], occupied[r], [False]]).astype(np.int8)
            edges = np.flatnonzero(np.diff(row))
            runs = {(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])}
        for run in list(open_):
            if run not in runs:
                out.append((open_.pop(run), r, *run))
        for run in runs:
            open_.setdefault(run, r)
    return out


def _without_holes(poly) -> list:
    """``poly`` cut by vertical lines through its holes into pieces without holes."""
    from shapely.geometry import LineString, Polygon
    from shapely.ops import split

    if not isinstance(poly, Polygon) or not poly.interiors:
        return [poly]
    hole = Polygon(poly.interiors[0])
    x = hole.representative_point().x
    y0, y1 = poly.bounds[1] - 1.0, poly.bounds[3] + 1.0
    out = []
    for piece in split(poly, LineString([(x, y0), (x, y1)])).geoms:
        out += _without_holes(piece)
    return out


# ---- the packaged maps --------------------------------------------------------------------------
def map_path(name: str):
    """The packaged GeoJSON file of map ``name`` (one of :data:`MAPS`), as a Traversable."""
    if name not in MAPS:
        check_keys({name: None}, MAPS, "map")
    return resources.files(__name__) / f"{name}.geojson"


def load(name: str, **changes: Any):
    """The scenario of a packaged map (``"warehouse"``, ``"campus"``, ``"harbour"``)."""
    return from_geojson(map_path(name), **changes)


def vertex_count(scenario) -> int:
    """Vertices of the area and every obstacle together."""
    return len(scenario.area) + sum(len(o) for o in scenario.obstacles)


def free_fraction(scenario) -> float:
    """The free space's area over the square Q's."""
    from shapely.geometry import Polygon
    from shapely.ops import unary_union

    shape = Polygon(scenario.area)
    if scenario.obstacles:
        shape = shape.difference(unary_union([Polygon(o) for o in scenario.obstacles]))
    return float(shape.area / (scenario.side * scenario.side))


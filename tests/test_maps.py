"""Maps: the GeoJSON and image loaders, the three packaged maps, the randomized obstacle family."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import unary_union

from tocc_env import Scenario, maps, scenarios
from tocc_env.paths import LinearPath
from tocc_env.risk import RiskObject

PAPER_TIMING = {"dt": 0.01, "horizon": 60.0, "disturbance": 1.0, "disturbance_frequency": 1.0,
                "rho": 1.2, "base_risk": 0.1, "frame_skip": 1}


def _free(sc: Scenario):
    shape = Polygon(sc.area)
    if sc.obstacles:
        shape = shape.difference(unary_union([Polygon(o) for o in sc.obstacles]))
    return shape


# ---- the packaged maps --------------------------------------------------------------------------
@pytest.mark.parametrize("name", maps.MAPS)
def test_map_loads_validates_and_is_small(name):
    sc = scenarios.get(name)
    assert sc.name == name and sc.side == 100.0 and sc.resolution == 100
    assert sc.speeds == (8.0, 10.0, 12.0, 9.0) and sc.initial_positions is None
    for key, value in PAPER_TIMING.items():
        assert getattr(sc, key) == value == getattr(scenarios.paper(), key), key
    assert sc.geodesic and sc.obstacles
    assert maps.vertex_count(sc) <= 60
    assert isinstance(_free(sc), Polygon)                 # one connected piece of free space
    assert sc.free_space.pieces == 1
    assert 0.5 < maps.free_fraction(sc) < 0.95
    moving = [o for o in sc.objects if not (isinstance(o.path, LinearPath)
                                            and o.path.velocity == (0.0, 0.0))]
    assert len(moving) >= 2
    assert sc.static_risk and sc.risk_zones


@pytest.mark.parametrize("name", maps.MAPS)
def test_map_risk_paths_stay_in_free_space(name):
    sc = scenarios.get(name)
    free = _free(sc).buffer(1e-6)
    for k, obj in enumerate(sc.objects):
        path = obj.path
        if path.kind == "waypoints":
            pts = list(path.waypoints)
            for a, b in zip(pts, pts[1:] + pts[:1]):
                assert free.contains(LineString([a, b])), (k, a, b)
        elif path.kind == "circle":
            assert free.contains(Point(path.center).buffer(path.radius).exterior), k
        else:
            assert path.velocity == (0.0, 0.0)
            assert free.contains(Point(path.start)), k


@pytest.mark.parametrize("name", maps.MAPS)
def test_map_round_trips(name, tmp_path):
    sc = scenarios.get(name)
    assert Scenario.from_dict(sc.to_dict()) == sc
    assert Scenario.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc
    maps.to_geojson(sc, tmp_path / "copy.geojson")
    assert Scenario.from_geojson(tmp_path / "copy.geojson") == sc
    assert maps.from_geojson(maps.to_geojson(sc)) == sc
    assert Scenario.from_geojson(maps.map_path(name)) == sc


def test_warehouse_racks_and_aisles():
    sc = scenarios.warehouse()
    assert len(sc.obstacles) == 10 and all(len(o) == 4 for o in sc.obstacles)
    racks = [Polygon(o) for o in sc.obstacles]
    for i, a in enumerate(racks):
        x0, y0, x1, y1 = a.bounds
        assert min(x1 - x0, y1 - y0) <= 4.0 and max(x1 - x0, y1 - y0) >= 20.0  # thin
        assert a.distance(Polygon(sc.area).exterior) >= 4.0
        for b in racks[i + 1:]:
            assert a.distance(b) >= 4.0                                          # aisles
    assert len({round(Polygon(o).bounds[1]) for o in sc.obstacles}) >= 2        # rows


def test_campus_buildings_are_apart_and_varied():
    sc = scenarios.campus()
    shapes = [Polygon(o) for o in sc.obstacles]
    assert {len(o) for o in sc.obstacles} >= {4, 5, 6}
    assert any(not s.equals(s.convex_hull) for s in shapes)                      # L-shapes
    for i, a in enumerate(shapes):
        for b in shapes[i + 1:]:
            assert a.distance(b) >= 4.0


def test_harbour_coastline_is_a_non_convex_area():
    sc = scenarios.harbour()
    coast = Polygon(sc.area)
    assert coast.convex_hull.area > 1.1 * coast.area
    assert sc.area != ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0))
    # Piers leave the land: they overlap the area's outside.
    assert any(not coast.contains(Polygon(o)) for o in sc.obstacles)


def test_presets_registered_and_take_changes():
    for name in (*maps.MAPS, "randomized-obstacles"):
        assert name in scenarios.PRESETS
    assert scenarios.get("campus") == scenarios.campus() == maps.load("campus")
    short = scenarios.get("harbour", horizon=5.0, frame_skip=10)
    assert short.horizon == 5.0 and short.obstacles == scenarios.harbour().obstacles
    assert scenarios.get("randomized-obstacles", seed=5) == scenarios.randomized_obstacles(5)
    with pytest.raises(ValueError, match="did you mean 'harbour'"):
        scenarios.get("harbor")
    with pytest.raises(ValueError, match="did you mean 'campus'"):
        maps.map_path("campsu")


# ---- GeoJSON ------------------------------------------------------------------------------------
def _feature(role, kind, coords, **props):
    return {"type": "Feature", "properties": {"role": role, **props},
            "geometry": {"type": kind, "coordinates": coords}}


def _ring(*pts):
    return [list(p) for p in pts] + [list(pts[0])]


def _collection(*features, **members):
    return {"type": "FeatureCollection", "features": list(features), **members}


def _write(tmp_path, data, name="world.geojson"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_from_geojson_reads_every_role(tmp_path):
    data = _collection(
        _feature("obstacle", "Polygon", [_ring((10, 10), (20, 10), (20, 20), (10, 20))]),
        _feature("area", "Polygon", [_ring((0, 0), (90, 0), (90, 90), (0, 90)),
                                     _ring((60, 60), (70, 60), (70, 70))]),
        _feature("obstacle", "MultiPolygon", [[_ring((30, 30), (40, 30), (40, 40, 5.0))],
                                              [_ring((50, 10), (55, 10), (55, 15), (50, 15))]],
                 name="two sheds"),
        _feature("risk", "Point", [80, 20], weight=3, sigma=5),
        _feature("risk", "MultiPoint", [[5, 80], [6, 81]], weight=1.5, sigma=2),
        _feature("risk", "Polygon", [_ring((0, 0), (30, 0), (30, 5), (0, 5))], weight=0.5),
        tocc={"speeds": [5, 6], "horizon": 10.0, "objects": [
            {"amplitude": 2.0, "sigma": 4.0,
             "path": {"kind": "circle", "center": [45, 45], "radius": 5, "omega": 0.1}}]},
        properties={"base_risk": 0.3, "horizon": 20.0},   # "tocc" wins on horizon
    )
    sc = Scenario.from_geojson(_write(tmp_path, data))
    assert sc.name == "world" and sc.speeds == (5.0, 6.0) and sc.horizon == 10.0
    assert sc.base_risk == 0.3
    assert sc.area == ((0.0, 0.0), (90.0, 0.0), (90.0, 90.0), (0.0, 90.0))
    # the area's hole first, then the obstacle features in file order (a MultiPolygon's parts)
    assert sc.obstacles == (((60.0, 60.0), (70.0, 60.0), (70.0, 70.0)),
                            ((10.0, 10.0), (20.0, 10.0), (20.0, 20.0), (10.0, 20.0)),
                            ((30.0, 30.0), (40.0, 30.0), (40.0, 40.0)),
                            ((50.0, 10.0), (55.0, 10.0), (55.0, 15.0), (50.0, 15.0)))
    assert len(sc.objects) == 4 and sc.objects[0].path.kind == "circle"
    assert sc.objects[1] == RiskObject(3.0, 5.0, LinearPath((80.0, 20.0), (0.0, 0.0)))
    assert [o.path.start for o in sc.objects[2:]] == [(5.0, 80.0), (6.0, 81.0)]
    assert sc.objects[1].path.position(37.0, sc.side) == (80.0, 20.0)     # it stays put
    assert sc.risk_zones == ((0.5, ((0.0, 0.0), (30.0, 0.0), (30.0, 5.0), (0.0, 5.0))),)
    # keywords replace whole fields; a file without speeds gets the paper's team
    bare = maps.from_geojson(_collection(
        _feature("obstacle", "Polygon", [_ring((10, 10), (20, 10), (20, 20))])),
        name="bare", obstacles=(), horizon=2.0)
    assert bare.name == "bare" and bare.obstacles == () and bare.horizon == 2.0
    assert bare.speeds == (8.0, 10.0, 12.0, 9.0) and not bare.geodesic


def _error(tmp_path, data, exc=ValueError):
    path = _write(tmp_path, data)
    with pytest.raises(exc) as info:
        Scenario.from_geojson(path)
    assert str(path) in str(info.value)
    return str(info.value)


SQUARE = [_ring((10, 10), (20, 10), (20, 20), (10, 20))]


def test_geojson_errors_name_what_is_wrong(tmp_path):
    msg = _error(tmp_path, _collection(_feature("area", "Polygon", [_ring((0, 0), (50, 0), (0, 50))]),
                                       _feature("obstacle", "LineString", [[0, 0], [5, 5]])))
    assert "features[1]" in msg
    assert "LineString is not allowed for role 'obstacle'; allowed: Polygon, MultiPolygon" in msg
    msg = _error(tmp_path, _collection(_feature("area", "MultiPolygon", [SQUARE])))
    assert "MultiPolygon is not allowed for role 'area'; allowed: Polygon" in msg
    msg = _error(tmp_path, _collection(_feature("risk", "LineString", [[0, 0], [5, 5]], weight=1)))
    assert "allowed: Point, MultiPoint, Polygon, MultiPolygon" in msg
    msg = _error(tmp_path, _collection(_feature("obstacel", "Polygon", SQUARE)))
    assert "features[0]" in msg and "unknown role 'obstacel'" in msg
    assert "did you mean 'obstacle'" in msg and "'area', 'obstacle', 'risk'" in msg
    no_role = _feature("obstacle", "Polygon", SQUARE)
    no_role["properties"] = {"name": "shed"}
    assert "has no property 'role'" in _error(tmp_path, _collection(no_role))
    msg = _error(tmp_path, _collection(_feature("risk", "Point", [5, 5], sigma=2)))
    assert "features[0]" in msg and "'weight'" in msg
    msg = _error(tmp_path, _collection(_feature("risk", "Polygon", SQUARE, wieght=2)))
    assert "'weight'" in msg and "'wieght'" in msg
    assert "'sigma'" in _error(tmp_path, _collection(_feature("risk", "Point", [5, 5], weight=2)))
    msg = _error(tmp_path, _collection(_feature("risk", "Point", [5, 5], weight=-1, sigma=2)))
    assert "property 'weight'" in msg and ">= 0" in msg
    msg = _error(tmp_path, _feature("obstacle", "Polygon", SQUARE))
    assert "FeatureCollection is expected" in msg and "'Feature'" in msg
    assert "FeatureCollection is expected" in _error(tmp_path, "[1, 2]")
    assert "'features' must be a list" in _error(tmp_path, {"type": "FeatureCollection"},
                                                 TypeError)
    msg = _error(tmp_path, _collection(tocc={"speds": [1.0]}))
    assert "'tocc'" in msg and "'speds'" in msg and "did you mean 'speeds'" in msg
    msg = _error(tmp_path, _collection(_feature(
        "obstacle", "Polygon", [_ring((10, 10), (30, 10), (30, 30), (10, 30)),
                                _ring((15, 15), (20, 15), (20, 20))])))
    assert "may not have holes" in msg
    msg = _error(tmp_path, _collection(_feature("area", "Polygon", [_ring((0, 0), (9, 0), (0, 9))]),
                                       _feature("area", "Polygon", [_ring((0, 0), (8, 0), (0, 8))])))
    assert "features[1]" in msg and "second 'area'" in msg
    msg = _error(tmp_path, _collection(_feature("obstacle", "Polygon", [[[0, 0], [1, 1, 2, 3]]])))
    assert "features[0]" in msg and "[x, y]" in msg
    # what the scenario itself refuses, with the file named
    bowtie = [_ring((10, 10), (20, 20), (20, 10), (10, 20))]
    msg = _error(tmp_path, _collection(_feature("obstacle", "Polygon", bowtie)))
    assert "obstacles[0] is not a simple polygon" in msg
    wall = [_ring((50, -1), (52, -1), (52, 101), (50, 101))]
    msg = _error(tmp_path, _collection(_feature("obstacle", "Polygon", wall)))
    assert "2 pieces" in msg and "allow_disconnected" in msg
    split = Scenario.from_geojson(_write(tmp_path, _collection(
        _feature("obstacle", "Polygon", wall))), allow_disconnected=True)
    assert split.free_space.pieces == 2


def test_geojson_bad_json_names_file_and_position(tmp_path):
    path = _write(tmp_path, '{"type": "FeatureCollection",\n "features": [,]}', "broken.geojson")
    with pytest.raises(ValueError) as info:
        Scenario.from_geojson(path)
    msg = str(info.value)
    assert "broken.geojson" in msg and "not valid JSON" in msg
    assert "line 2 column 15" in msg
    with pytest.raises(FileNotFoundError, match="nowhere.geojson"):
        Scenario.from_geojson(tmp_path / "nowhere.geojson")
    with pytest.raises(ValueError, match="did you mean 'horizon'"):
        Scenario.from_geojson(maps.map_path("campus"), horizn=3.0)


# ---- images -------------------------------------------------------------------------------------
def _png(tmp_path, pixels, mode="L", name="map.png"):
    path = tmp_path / name
    Image.fromarray(np.asarray(pixels, dtype=np.uint8), "L").convert(mode).save(path)
    return path


def _hausdorff_ok(poly, expect, tol):
    return Polygon(poly).hausdorff_distance(expect) <= tol


def test_from_image_reproduces_a_rectangle_within_a_pixel(tmp_path):
    img = np.full((80, 80), 255)
    img[10:30, 20:50] = 0          # rows 10-29 (from the top), columns 20-49
    px = 100.0 / 80
    sc = Scenario.from_image(_png(tmp_path, img), side=100.0)
    assert sc.name == "map" and sc.speeds == (8.0, 10.0, 12.0, 9.0)
    assert sc.area == ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0))
    (rect,) = sc.obstacles
    expect = box(20 * px, (80 - 30) * px, 50 * px, (80 - 10) * px)   # image row 0 is y = side
    assert len(rect) == 4 and _hausdorff_ok(rect, expect, px)
    assert Polygon(rect).symmetric_difference(expect).area < 1e-9    # exact, in fact
    # mode "1", and RGB (converted to L explicitly) give the same world
    assert Scenario.from_image(_png(tmp_path, img, "1", "bw.png")).obstacles == sc.obstacles
    assert Scenario.from_image(_png(tmp_path, img, "RGB", "rgb.png")).obstacles == sc.obstacles
    # the threshold: grey 100/255 ≈ 0.39 is occupied at 0.5, free at 0.3
    grey = np.where(img == 0, 100, 255)
    assert Scenario.from_image(_png(tmp_path, grey, name="g.png")).obstacles == sc.obstacles
    assert Scenario.from_image(_png(tmp_path, grey, name="g.png"), threshold=0.3).obstacles == ()
    # scenario fields pass through
    more = Scenario.from_image(_png(tmp_path, img), side=50.0, speeds=(3.0,), name="lot",
                               horizon=5.0)
    assert more.side == 50.0 and more.speeds == (3.0,) and more.name == "lot"
    assert _hausdorff_ok(more.obstacles[0], box(12.5, 31.25, 31.25, 43.75), px / 2)


def test_from_image_shapes_are_simplified_and_holes_cut(tmp_path):
    n = 120
    yy, xx = np.mgrid[:n, :n]
    img = np.full((n, n), 255)
    img[(xx - 30) ** 2 + (yy - 30) ** 2 < 18 ** 2] = 0                      # a disk
    img[(np.abs(xx - yy) < 4) & (xx > 60) & (xx < 110)] = 0                 # a diagonal bar
    ring = (xx - 85) ** 2 + (yy - 30) ** 2
    img[(ring < 22 ** 2) & (ring > 14 ** 2)] = 0                            # a closed ring
    occupied = (img < 128)
    path = _png(tmp_path, img)
    with pytest.raises(ValueError, match="allow_disconnected"):
        Scenario.from_image(path, side=120.0)                              # the ring's inside
    sc = Scenario.from_image(path, side=120.0, allow_disconnected=True)
    assert sum(len(o) for o in sc.obstacles) <= 100
    assert sc.free_space.pieces == 2
    pixels = unary_union([box(c, n - r - 1, c + 1, n - r) for r, c in zip(*np.nonzero(occupied))])
    union = unary_union([Polygon(o) for o in sc.obstacles])
    assert union.hausdorff_distance(pixels) <= 1.0 + 1e-9
    assert abs(union.area - occupied.sum()) < 0.02 * occupied.sum()
    exact = Scenario.from_image(path, side=120.0, allow_disconnected=True, simplify=0.0)
    assert abs(unary_union([Polygon(o) for o in exact.obstacles]).area - occupied.sum()) < 1e-6
    assert all(Polygon(o).is_valid for o in exact.obstacles)


def test_from_image_non_square_and_packaged_example(tmp_path):
    img = np.full((40, 80), 255)
    img[0:10, 0:10] = 0                           # the top-left corner of a wide image
    sc = Scenario.from_image(_png(tmp_path, img), side=100.0)
    assert sc.area == ((0.0, 0.0), (100.0, 0.0), (100.0, 50.0), (0.0, 50.0))
    assert Polygon(sc.obstacles[0]).equals(box(0.0, 37.5, 12.5, 50.0))
    example = Scenario.from_image(maps.resources.files(maps) / "example_occupancy.png",
                                  risk=maps.resources.files(maps) / "example_risk.png")
    assert example.free_space.pieces == 1 and 2 <= len(example.obstacles) <= 8
    assert np.asarray(example.risk_raster).shape == (50, 50)


@pytest.mark.parametrize("mode", ["RGBA", "P", "I;16", "LA", "I", "F"])
def test_from_image_refuses_other_modes(tmp_path, mode):
    path = tmp_path / ("map.tiff" if mode in ("I", "F") else "map.png")
    Image.fromarray(np.full((8, 8), 255, np.uint8), "L").convert(mode).save(path)
    with pytest.raises(ValueError) as info:
        Scenario.from_image(path)
    msg = str(info.value)
    assert f"mode {mode!r}" in msg and "'1', 'L', 'RGB'" in msg and str(path) in msg


def test_risk_image_orientation_scale_and_checks(tmp_path):
    occ = _png(tmp_path, np.full((20, 20), 255), name="occ.png")
    risk = np.zeros((10, 10))
    risk[0, 0] = 255                                     # top-left of the image
    risk[9, 9] = 51                                      # bottom-right: 0.2
    sc = Scenario.from_image(occ, side=100.0, risk=_png(tmp_path, risk, name="risk.png"),
                             risk_scale=2.5)
    raster = np.asarray(sc.risk_raster)
    assert raster.shape == (10, 10) and sc.obstacles == () and not sc.geodesic
    iy, ix = np.unravel_index(raster.argmax(), raster.shape)
    assert (iy, ix) == (9, 0)                            # row 0 of the raster is y = 0: high y
    assert raster[9, 0] == 2.5 and raster[0, 9] == pytest.approx(0.5)
    assert np.count_nonzero(raster) == 2
    with pytest.raises(ValueError, match=r"mode 'RGB'.*'L'"):
        Scenario.from_image(occ, risk=_png(tmp_path, risk, "RGB", "rgb.png"))
    with pytest.raises(ValueError, match="aspect"):
        Scenario.from_image(occ, risk=_png(tmp_path, np.zeros((10, 12)), name="wide.png"))
    # a wide map's raster is padded with zeros above it to cover Q
    wide = Scenario.from_image(_png(tmp_path, np.full((10, 20), 255), name="w.png"),
                               risk=_png(tmp_path, np.full((5, 10), 255), name="wr.png"))
    full = np.asarray(wide.risk_raster)
    assert full.shape == (10, 10) and (full[:5] == 1.0).all() and (full[5:] == 0.0).all()
    with pytest.raises(ValueError, match="threshold"):
        Scenario.from_image(occ, threshold=2.0)


# ---- the randomized obstacle family -------------------------------------------------------------
def test_obstacle_family_is_seeded_connected_and_small():
    a, b = scenarios.randomized_obstacles(11), scenarios.randomized_obstacles(11)
    assert a == b and a.obstacles != scenarios.randomized_obstacles(12).obstacles
    counts, kinds = set(), set()
    for seed in range(60):
        sc = scenarios.randomized_obstacles(seed)
        plain = scenarios.randomized(seed)
        assert sc.name == "randomized-obstacles"
        assert (sc.speeds, sc.objects, sc.base_risk, sc.disturbance) == \
            (plain.speeds, plain.objects, plain.base_risk, plain.disturbance)
        assert 3 <= len(sc.obstacles) <= 10 and maps.vertex_count(sc) <= 60
        assert isinstance(_free(sc), Polygon) and sc.geodesic
        # passages stay at least 3 m wide: the free space minus the grown obstacles is one piece
        grown = Polygon(sc.area).difference(
            unary_union([Polygon(o) for o in sc.obstacles]).buffer(1.5 - 1e-6))
        assert isinstance(grown, Polygon)
        for o in sc.obstacles:
            assert all(0.0 <= v <= 100.0 for p in o for v in p)
        counts.add(len(sc.obstacles))
        kinds |= {len(o) for o in sc.obstacles}
    assert kinds == {3, 4, 5} and len(counts) >= 5
    assert scenarios.randomized_obstacles(3).free_space.pieces == 1
    team = scenarios.randomized_obstacles(4, n_robots=7, frame_skip=10)
    assert team.n_robots == 7 and team.frame_skip == 10


def test_obstacle_family_keeps_given_starts_free():
    starts = [(float(x), float(y)) for x, y in np.random.default_rng(0).uniform(5, 95, (12, 2))]
    for seed in range(15):
        sc = scenarios.randomized_obstacles(seed, n_robots=12, initial_positions=starts)
        assert all(sc.where_blocked(p) == "" for p in starts)
        assert sc.initial_positions == tuple(starts)


def test_randomized_family_default_is_unchanged():
    # obstacles=False samples exactly what the family drew before it had the field: the same
    # scenario and the same generator state afterwards.
    for n, changes in ((4, {}), (6, {"frame_skip": 10})):
        family = scenarios.RandomizedFamily(n, changes)
        assert family.obstacles is False
        for seed in range(8):
            r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
            assert family.sample(r1) == scenarios.randomized(r2, n_robots=n, **changes)
            assert r1.bit_generator.state == r2.bit_generator.state
    fam = scenarios.RandomizedFamily(n_robots=5, obstacles=True)
    r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
    drawn = fam.sample(r1)
    assert drawn == scenarios.randomized_obstacles(r2, n_robots=5) and drawn.obstacles
    assert drawn.n_robots == 5
    with pytest.raises(TypeError, match="obstacles must be a bool"):
        scenarios.RandomizedFamily(obstacles="yes")
    assert math.isfinite(maps.free_fraction(drawn))

"""tocc_env.geometry.FreeSpace against the independent visibility-graph reference
(tests/_visibility_reference.py), its paths and wall sliding, and the world validation errors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import shapely
from _visibility_reference import WORLDS, Reference, free_points, random_rectangles
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon

from tocc_env import scenarios

RANDOM_SEEDS = (0, 1, 2)


def world(name):
    """(scenario, reference) of a named world or ``"random<seed>"``."""
    if name.startswith("random"):
        changes = {"obstacles": random_rectangles(np.random.default_rng(int(name[6:])))}
    else:
        changes = WORLDS[name]
    sc = scenarios.paper(**changes)
    return sc, Reference.from_scenario(sc)


NAMES = [*WORLDS, *(f"random{s}" for s in RANDOM_SEEDS)]
_CACHE: dict = {}


def cached(name):
    if name not in _CACHE:
        _CACHE[name] = world(name)
    return _CACHE[name]


def tolerance(d, bends, side):
    """FreeSpace moves its corners 1e-7·side into free space: a bend there lengthens a path by
    at most about twice that; the reference's own nudge is 100× smaller."""
    return 1e-6 * d + 2.5e-7 * side * bends + 1e-9 * side


# -- the free space itself -------------------------------------------------------------------

@pytest.mark.parametrize("name", NAMES)
def test_mask_and_reflex_vertices_match_the_reference(name):
    sc, ref = cached(name)
    fs = sc.free_space
    assert sc.geodesic
    np.testing.assert_array_equal(fs.mask, ref.mask)
    # FreeSpace keeps exactly the reflex corners, each moved a hair into free space.
    corners = ref.reflex_corners
    assert len(fs.vertices) == len(corners)
    gap = np.hypot(*(fs.vertices[:, None, :] - corners[None, :, :]).transpose(2, 0, 1))
    assert (gap.min(axis=1) < 1e-6 * sc.side).all()
    assert (gap.min(axis=0) < 1e-6 * sc.side).all()
    assert fs.contains(fs.vertices).all()
    assert shapely.contains_xy(ref.shape, fs.vertices[:, 0], fs.vertices[:, 1]).all()


@pytest.mark.parametrize("name", NAMES)
def test_vertex_distances_and_cell_table_match_the_reference(name):
    sc, ref = cached(name)
    fs = sc.free_space
    d, _ = ref.distances(fs.vertices, fs.vertices)
    np.testing.assert_allclose(fs.vertex_distance, d, rtol=1e-6, atol=1e-6 * sc.side)
    table = fs.table                                   # (n², V)
    free = fs.mask.ravel()
    assert np.isinf(table[~free]).all()
    d, _ = ref.distances(fs.vertices, ref.cells)       # (V, G): the free cells in row-major order
    got = table[free].T
    assert np.isfinite(got).all()
    err = np.abs(got - d)
    assert (err <= 1e-6 * d + 5e-7 * sc.side).all(), err.max()


@pytest.mark.parametrize("name", NAMES)
def test_distance_matches_the_reference_between_random_free_points(name):
    sc, ref = cached(name)
    fs = sc.free_space
    rng = np.random.default_rng(7)
    a, b = free_points(ref, rng, 25), free_points(ref, rng, 25)
    want, _ = ref.distances(a, b)
    got = np.array([[fs.distance(p, q) for q in b] for p in a])
    bends = np.array([[len(fs.shortest_path(p, q)) - 2 for q in b] for p in a])
    assert (np.abs(got - want) <= tolerance(want, bends, sc.side)).all(), \
        np.max(np.abs(got - want) / want)
    # A FreeSpace path is a real free path: never shorter than the true shortest one.
    assert (got >= want - 1e-8 * sc.side).all()
    # Most pairs in these worlds do need a detour.
    if name != "U":
        assert (bends > 0).mean() > 0.05


def test_the_diagonal_through_two_corners_is_blocked():
    # The segment (10.5, 10.5) → (40.5, 40.5) runs through the corners (20, 20) and (30, 30) of
    # the square [20, 30]², across its interior: no straight sight line.
    sc, ref = cached("diagonal")
    fs = sc.free_space
    a, b = np.array([10.5, 10.5]), np.array([40.5, 40.5])
    assert not fs.in_sight(a, b)
    assert ref.blocked(a, b)[0]
    assert fs.distance(a, b) > np.hypot(*(b - a)) + 1.0
    assert fs.distance(a, b) == pytest.approx(ref.distance(a, b), rel=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_shortest_path_is_a_free_polyline_of_the_distances_length(name):
    sc, ref = cached(name)
    fs = sc.free_space
    rng = np.random.default_rng(11)
    room = ref.shape.buffer(1e-6)
    pts = free_points(ref, rng, 40)
    for p, q in zip(pts[:20], pts[20:]):
        path = fs.shortest_path(p, q)
        assert path.shape[1] == 2 and len(path) >= 2
        np.testing.assert_array_equal(path[0], p)
        np.testing.assert_array_equal(path[-1], q)
        length = np.hypot(*np.diff(path, axis=0).T).sum()
        assert length == pytest.approx(fs.distance(p, q), rel=1e-12)
        for u, v in itertools.pairwise(path):
            assert room.contains(LineString([u, v])), (p, q, u, v)
        # Inner corners are FreeSpace vertices.
        for c in path[1:-1]:
            assert np.hypot(*(fs.vertices - c).T).min() == 0.0


def test_disconnected_free_space():
    wall = ((-5.0, 40.0), (105.0, 40.0), (105.0, 50.0), (-5.0, 50.0))
    sc = scenarios.paper(obstacles=(wall,), allow_disconnected=True)
    fs = sc.free_space
    assert fs.pieces == 2
    a, b = np.array([50.0, 10.0]), np.array([50.0, 90.0])
    assert fs.distance(a, b) == np.inf
    with pytest.raises(ValueError, match="different pieces"):
        fs.shortest_path(a, b)
    assert fs.distance(a, [70.0, 20.0]) == pytest.approx(np.hypot(20.0, 10.0))
    ref = Reference.from_scenario(sc)
    assert ref.distance(a, b) == np.inf


# -- sliding along walls ----------------------------------------------------------------------

def _in_free_space(sc, p):
    """Independently of FreeSpace: in the area (boundary included), in no obstacle's interior."""
    q = Point(float(p[0]), float(p[1]))
    return Polygon(sc.area).intersects(q) and not any(Polygon(o).contains(q)
                                                      for o in sc.obstacles)


SLIDE_WORLDS = ["mixed", "diagonal", "U+obstacle", "random1"]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(SLIDE_WORLDS), seed=st.integers(0, 2**32 - 1),
       reach=st.sampled_from([0.5, 5.0, 30.0, 150.0]), steps=st.integers(1, 6))
def test_slide_never_ends_in_an_obstacle_or_outside_the_area(name, seed, reach, steps):
    sc, ref = cached(name)
    fs = sc.free_space
    rng = np.random.default_rng(seed)
    pos = free_points(ref, rng, 8)
    for _ in range(steps):   # repeated pushes: robots pinned against walls and into corners
        move = rng.normal(size=(8, 2)) * reach
        if rng.uniform() < 0.3:   # aim straight at obstacle corners, the hardest case
            corners = ref.corners[rng.integers(len(ref.corners), size=8)]
            move = (corners - pos) * rng.uniform(0.9, 2.0, (8, 1))
        out = fs.slide(pos, pos + move)
        assert out.shape == pos.shape and np.isfinite(out).all()
        for p in out:
            assert _in_free_space(sc, p), (name, p)
        assert fs.contains(out).all()
        # Walls only take displacement away.
        assert (np.hypot(*(out - pos).T) <= np.hypot(*move.T) * (1 + 1e-9) + 1e-9).all()
        pos = out


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(SLIDE_WORLDS), seed=st.integers(0, 2**32 - 1))
def test_a_move_that_crosses_no_wall_is_unchanged(name, seed):
    sc, ref = cached(name)
    fs = sc.free_space
    rng = np.random.default_rng(seed)
    pos = free_points(ref, rng, 16)
    end = pos + rng.normal(size=(16, 2)) * 4.0
    clear = np.array([ref.shape.contains(LineString([p, e]))
                      and ref.shape.exterior.distance(LineString([p, e])) > 1e-6
                      and all(r.distance(LineString([p, e])) > 1e-6 for r in ref.shape.interiors)
                      for p, e in zip(pos, end)])
    out = fs.slide(pos, end)
    np.testing.assert_allclose(out[clear], end[clear], rtol=0, atol=1e-12 * sc.side)


@settings(max_examples=40, deadline=None)
@given(name=st.sampled_from(SLIDE_WORLDS + ["warehouse", "campus", "harbour"]),
       seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([0.0, 1e-12, 1e-10, 1e-6, 1e-2]))
def test_the_compiled_side_test_agrees_with_shapely_wherever_it_decides(name, seed, scale):
    """slide()'s compiled test of which side of the boundary a point is on (exact on
    axis-aligned walls, shapely only within 1e-11 of the side of a slanted one): the same answer
    as FreeSpace.contains, on points anywhere in and around Q, on the walls and at
    ``scale``·side from them."""
    from tocc_env.geometry import _SURE, _free_or_near
    sc = scenarios.get(name) if name in ("warehouse", "campus", "harbour") else cached(name)[0]
    fs = sc.free_space
    rng = np.random.default_rng(seed)
    edges = fs.edges[rng.integers(len(fs.edges), size=300)]
    on = edges[:, :2] + rng.uniform(0, 1, (300, 1)) * (edges[:, 2:] - edges[:, :2])
    points = np.vstack([rng.uniform(-0.1, 1.1, (300, 2)) * sc.side, fs.edges[:, :2],
                        on + rng.normal(size=(300, 2)) * scale * sc.side])
    state = np.empty(len(points), dtype=np.int8)
    _free_or_near(points, fs.edges, _SURE * sc.side, state)
    sure = state >= 0
    assert sure[:300].mean() > 0.9   # points at random are almost never that near a wall
    np.testing.assert_array_equal(state[sure] == 1, fs.contains(points[sure]))


def test_slide_goes_along_the_wall_it_hits():
    sc = scenarios.paper(obstacles=(((20.0, 20.0), (40.0, 20.0), (40.0, 40.0), (20.0, 40.0)),))
    fs = sc.free_space
    # Into the square's left wall x = 20 at y = 32.5, then along it by the rest's y part.
    out = fs.slide(np.array([[10.0, 30.0]]), np.array([[30.0, 35.0]]))
    np.testing.assert_allclose(out[0], [20.0, 35.0], atol=1e-6)
    assert out[0, 0] < 20.0
    # Straight at a wall: stops just short of it.
    out = fs.slide(np.array([[10.0, 30.0]]), np.array([[30.0, 30.0]]))
    np.testing.assert_allclose(out[0], [20.0, 30.0], atol=1e-6)
    # Out of the area: stopped at its edge, moved along it.
    out = fs.slide(np.array([[90.0, 50.0]]), np.array([[110.0, 60.0]]))
    np.testing.assert_allclose(out[0], [100.0, 60.0], atol=1e-6)
    assert out[0, 0] <= 100.0


# -- validation --------------------------------------------------------------------------------

BOX = ((10.0, 10.0), (30.0, 10.0), (30.0, 30.0), (10.0, 30.0))


@pytest.mark.parametrize("changes, pattern", [
    ({"obstacles": (((10, 10), (30, 30), (30, 10), (10, 30)),)},
     r"obstacles\[0\] is not a simple polygon"),
    ({"obstacles": (BOX, ((50, 50), (70, 70), (70, 50), (50, 70)))},
     r"obstacles\[1\] is not a simple polygon"),
    ({"area": ((0, 0), (100, 100), (100, 0), (0, 100))}, r"area is not a simple polygon"),
    ({"obstacles": (((-5, 40), (105, 40), (105, 50), (-5, 50)),)},
     r"obstacles cut the free space into 2 pieces.*allow_disconnected"),
    ({"area": WORLDS["U"]["area"], "obstacles": (((-5, 40), (35, 40), (35, 50), (-5, 50)),)},
     r"obstacles cut the free space into 2 pieces"),
    ({"obstacles": (BOX,), "initial_positions": ((20, 20), (50, 50), (60, 60), (70, 70))},
     r"initial_positions\[0\] = \(20\.0, 20\.0\) is inside obstacles\[0\]"),
    ({"obstacles": (((60, 60), (80, 60), (80, 80)), BOX),
          "initial_positions": ((50, 50), (20, 20), (60, 61), (70, 70))},
     r"initial_positions\[1\] = \(20\.0, 20\.0\) is inside obstacles\[1\]"),
    ({"area": ((0, 0), (50, 0), (50, 50), (0, 50)),
          "initial_positions": ((20, 20), (80, 80), (10, 10), (30, 30))},
     r"initial_positions\[1\] = \(80\.0, 80\.0\) is outside the area"),
    ({"area": ((0, 0), (150, 0), (150, 100), (0, 100))}, r"area must lie inside Q"),
    ({"area": ((-1, 0), (100, 0), (100, 100))}, r"area must lie inside Q"),
    ({"obstacles": (((10, 10), (30, 30)),)}, r"obstacles\[0\] must have at least 3 vertices"),
    ({"area": ((10, 10), (30, 30))}, r"area must have at least 3 vertices"),
    ({"obstacles": (((10, 10), (20, 20), (30, 30)),)}, r"obstacles\[0\]"),
    ({"obstacles": (((-1, -1), (101, -1), (101, 101), (-1, 101)),)}, r"no free space"),
])
def test_world_errors_name_the_field(changes, pattern):
    with pytest.raises(ValueError, match=pattern):
        scenarios.paper(**changes)


def test_a_cut_is_accepted_when_allowed_and_closed_rings_are_read():
    wall = ((-5, 40), (105, 40), (105, 50), (-5, 50))
    assert scenarios.paper(obstacles=(wall,), allow_disconnected=True).free_space.pieces == 2
    sc = scenarios.paper(obstacles=((*BOX, BOX[0]),))   # GeoJSON's closed ring
    assert sc.obstacles == (BOX,)
    assert scenarios.paper().geodesic is False
    assert scenarios.paper(area=WORLDS["U"]["area"]).geodesic is True


# -- the geodesic kernel's layout ---------------------------------------------------------------

@pytest.mark.parametrize("name", ["mixed", "U", "random0"])
def test_tiles_lay_out_the_table_and_cells_tile_by_tile(name):
    sc, _ = cached(name)
    fs = sc.free_space
    n, V, tile = fs.resolution, len(fs.vertices), 16
    nt = -(-n // tile)
    box, tmin, table, cells = fs.tiles(tile)
    assert table.shape == (V, nt * nt, tile * tile) and cells.shape == (nt * nt, 3, tile * tile)
    want = fs.table.T.reshape(V, n, n)
    for t in (0, nt + 1, nt * nt - 1):   # a full tile and a tile at the grid's edge
        tr, tc = divmod(t, nt)
        rows, cols = min(tile, n - tr * tile), min(tile, n - tc * tile)
        got = table[:, t].reshape(V, tile, tile)
        np.testing.assert_array_equal(
            got[:, :rows, :cols], want[:, tr * tile:tr * tile + rows, tc * tile:tc * tile + cols])
        assert np.isinf(got[:, rows:]).all() and np.isinf(got[:, :, cols:]).all()   # padding
        x, y, start = cells[t].reshape(3, tile, tile)
        iy, ix = tr * tile + np.arange(rows), tc * tile + np.arange(cols)
        np.testing.assert_array_equal(x[:rows, :cols], np.broadcast_to(fs.centres[ix], (rows, cols)))
        np.testing.assert_array_equal(y[:rows, :cols].T, np.broadcast_to(fs.centres[iy], (cols, rows)))
        free = np.zeros((tile, tile), dtype=bool)
        free[:rows, :cols] = fs.mask[np.ix_(iy, ix)]
        np.testing.assert_array_equal(start, np.where(free, np.inf, 0.0))
        if free.any():
            np.testing.assert_array_equal(box[t], [x[free].min(), x[free].max(), y[free].min(),
                                                   y[free].max()])
            np.testing.assert_array_equal(tmin[t], got.reshape(V, -1)[:, free.ravel()].min(axis=1))
        else:
            assert box[t, 0] > box[t, 1]


def test_only_edges_with_free_space_behind_them_cast_shadows():
    sc, _ = cached("mixed")
    fs = sc.free_space
    # The square area's walls have nothing behind them; every obstacle wall has.
    on_area = np.array([(x0 == x1 and x0 in (0.0, sc.side)) or (y0 == y1 and y0 in (0.0, sc.side))
                        for x0, y0, x1, y1 in fs.edges])
    assert on_area.sum() == 4
    np.testing.assert_array_equal(fs.casts, ~on_area)
    # Each corner record holds the corner next to its vertex and the ring's vertices beside it.
    assert fs.corners.shape == (len(fs.vertices), 6)
    assert (np.hypot(*(fs.corners[:, :2] - fs.vertices).T) < 1e-6 * sc.side).all()

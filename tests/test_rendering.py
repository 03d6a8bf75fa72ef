"""Tests for tocc_env.rendering: frame layout, colours, GIF writing and input checks."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tocc_env import rendering
from tocc_env.rendering import RISK_LUT, render_frame, speed_colors, write_gif

SIDE = 10.0


def _scene(n: int = 8, n_robots: int = 3):
    rng = np.random.default_rng(0)
    density = rng.uniform(0.0, 1.0, (n, n))
    labels = np.zeros((n, n), dtype=np.int32)
    labels[:, n // 2 :] = 1
    positions = rng.uniform(1.0, SIDE - 1.0, (n_robots, 2))
    speeds = np.linspace(1.0, 2.0, n_robots)
    return density, labels, positions, speeds


def _close(pixel: np.ndarray, color: np.ndarray, tol: int = 3) -> bool:
    return bool(np.all(np.abs(pixel.astype(int) - np.asarray(color, dtype=int)) <= tol))


def _empty_team():
    return np.zeros((0, 2)), np.zeros(0)


# ---------------------------------------------------------------------------
# layout


@pytest.mark.parametrize(("n", "size"), [(8, 64), (7, 100), (50, 16)])
def test_shape_and_dtype(n, size):
    density, labels, positions, speeds = _scene(n)
    img = render_frame(density, labels, positions, speeds, SIDE, size=size)
    assert img.shape == (size, size, 3)
    assert img.dtype == np.uint8


def test_inputs_not_modified_and_deterministic():
    density, labels, positions, speeds = _scene()
    copies = [a.copy() for a in (density, labels, positions, speeds)]
    a = render_frame(density, labels, positions, speeds, SIDE, size=64)
    b = render_frame(density, labels, positions, speeds, SIDE, size=64)
    np.testing.assert_array_equal(a, b)
    for orig, copy in zip((density, labels, positions, speeds), copies):
        np.testing.assert_array_equal(orig, copy)


def test_field_is_y_up():
    # density grows with iy (north), so image row 0 must be the brightest.
    n, size = 4, 64
    density = np.repeat(np.arange(n, dtype=float)[:, None], n, axis=1)
    labels = np.zeros((n, n), dtype=np.int32)
    img = render_frame(density, labels, *_empty_team(), SIDE, size=size)
    np.testing.assert_array_equal(img[0, 0], RISK_LUT[-1])
    np.testing.assert_array_equal(img[-1, 0], RISK_LUT[0])
    # ...and x runs left to right.
    img = render_frame(density.T.copy(), labels, *_empty_team(), SIDE, size=size)
    np.testing.assert_array_equal(img[0, -1], RISK_LUT[-1])
    np.testing.assert_array_equal(img[0, 0], RISK_LUT[0])


def test_robot_drawn_top_left_for_small_x_large_y():
    size = 200
    density = np.zeros((4, 4))
    labels = np.zeros((4, 4), dtype=np.int32)
    positions = np.array([[0.1 * SIDE, 0.9 * SIDE]])
    speeds = np.array([1.5])
    img = render_frame(density, labels, positions, speeds, SIDE, size=size)
    color = speed_colors(speeds)[0]
    spot = int(0.1 * size)  # row 20 (y = 0.9 side), column 20 (x = 0.1 side)
    assert _close(img[spot, spot], color)
    # The vertically mirrored spot holds only the field.
    np.testing.assert_array_equal(img[size - 1 - spot, spot], RISK_LUT[0])
    # Only the top-left quadrant was touched.
    changed = np.any(img != RISK_LUT[0], axis=2)
    ys, xs = np.nonzero(changed)
    assert ys.max() < size // 2 and xs.max() < size // 2


def test_density_max_sets_colour_scale():
    density = np.full((4, 4), 2.0)
    density[0, 0] = 0.5
    labels = np.zeros((4, 4), dtype=np.int32)
    img = render_frame(density, labels, *_empty_team(), SIDE, size=32, density_max=1.0)
    np.testing.assert_array_equal(img[0, 0], RISK_LUT[-1])  # saturates above the scale
    assert _close(img[-1, 0], RISK_LUT[127], tol=1)  # grid cell (0, 0) is bottom-left
    zero = render_frame(np.zeros((4, 4)), labels, *_empty_team(), SIDE, size=32)
    assert np.all(zero == RISK_LUT[0])


# ---------------------------------------------------------------------------
# boundaries


def test_vertical_boundary_exactly_between_cells():
    n, size = 8, 64  # 8 px per grid cell
    density = np.zeros((n, n))
    labels = np.zeros((n, n), dtype=np.int32)
    labels[:, 4:] = 1  # split at x = side/2, i.e. between pixel columns 31 and 32
    img = render_frame(density, labels, *_empty_team(), SIDE, size=size)
    line = np.all(img > 200, axis=2)
    expected = np.zeros((size, size), dtype=bool)
    expected[:, 31] = True
    np.testing.assert_array_equal(line, expected)
    np.testing.assert_array_equal(img[:, 30], np.broadcast_to(RISK_LUT[0], (size, 3)))
    np.testing.assert_array_equal(img[:, 32], np.broadcast_to(RISK_LUT[0], (size, 3)))


def test_horizontal_boundary_follows_y_up():
    n, size = 8, 64
    density = np.zeros((n, n))
    labels = np.zeros((n, n), dtype=np.int32)
    labels[6:, :] = 1  # the northern quarter: image rows 0..15
    img = render_frame(density, labels, *_empty_team(), SIDE, size=size)
    line = np.all(img > 200, axis=2)
    expected = np.zeros((size, size), dtype=bool)
    expected[15, :] = True
    np.testing.assert_array_equal(line, expected)


def test_single_owner_has_no_boundaries():
    labels = np.zeros((8, 8), dtype=np.int32)
    img = render_frame(np.zeros((8, 8)), labels, *_empty_team(), SIDE, size=64)
    assert np.all(img == RISK_LUT[0])


# ---------------------------------------------------------------------------
# shapes and colours


def test_shapes_at_and_beyond_corners_do_not_crash():
    density, labels, _, _ = _scene()
    corners = np.array([[0.0, 0.0], [SIDE, SIDE], [0.0, SIDE], [SIDE, 0.0], [-3.0, SIDE + 3.0]])
    speeds = np.arange(1.0, 6.0)
    for size in (16, 33, 128):
        img = render_frame(
            density,
            labels,
            corners,
            speeds,
            SIDE,
            objects=corners,
            centroids=corners,
            dispatched=np.ones(5, dtype=bool),
            accidents=corners,
            size=size,
        )
        assert img.shape == (size, size, 3)
    # Robots are drawn last, so each corner pixel shows its (clipped) robot.
    cols = speed_colors(speeds)
    for (row, col), k in (((0, 0), 2), ((0, -1), 1), ((-1, 0), 0), ((-1, -1), 3)):
        assert _close(img[row, col], cols[k])


def test_speed_colors_ramp():
    cols = speed_colors(np.array([1.0, 3.0, 2.0]))
    assert cols.shape == (3, 3) and cols.dtype == np.uint8
    slow, fast = cols[0].astype(int), cols[1].astype(int)
    assert slow[2] > slow[0]  # slowest is cool (blue)
    assert fast[0] > fast[2]  # fastest is warm (red)
    assert np.abs(slow - fast).sum() > 200
    same = speed_colors(np.array([2.0, 2.0]))
    np.testing.assert_array_equal(same[0], same[1])
    fixed = speed_colors(np.array([1.0]), vmin=1.0, vmax=3.0)
    np.testing.assert_array_equal(fixed[0], cols[0])
    assert speed_colors(np.zeros(0)).shape == (0, 3)


def test_faster_robot_drawn_in_different_colour():
    size = 128
    density = np.zeros((4, 4))
    labels = np.zeros((4, 4), dtype=np.int32)
    positions = np.array([[2.5, 5.0], [7.5, 5.0]])
    speeds = np.array([1.0, 2.0])
    img = render_frame(density, labels, positions, speeds, SIDE, size=size)
    slow_px = img[size // 2, size // 4]
    fast_px = img[size // 2, 3 * size // 4]
    cols = speed_colors(speeds)
    assert _close(slow_px, cols[0]) and _close(fast_px, cols[1])
    assert np.abs(slow_px.astype(int) - fast_px.astype(int)).sum() > 200


def test_overlays_draw_where_expected():
    size = 128
    density = np.zeros((4, 4))
    labels = np.zeros((4, 4), dtype=np.int32)
    positions = np.array([[5.0, 5.0]])
    speeds = np.array([1.0])
    base = render_frame(density, labels, positions, speeds, SIDE, size=size)

    def changed(**kw) -> np.ndarray:
        img = render_frame(density, labels, positions, speeds, SIDE, size=size, **kw)
        return np.any(img != base, axis=2)

    # Accident X at (2.5, 7.5): centre pixel (32, 32) turns red.
    diff = changed(accidents=np.array([[2.5, 7.5]]))
    assert diff[32, 32] and not diff[96, 96]
    img = render_frame(
        density, labels, positions, speeds, SIDE, size=size, accidents=np.array([[2.5, 7.5]])
    )
    r, g, b = img[32, 32].astype(int)
    assert r > 180 and g < 90 and b < 90
    # Object ring at (7.5, 2.5): ring drawn around, centre-right quadrant only.
    diff = changed(objects=np.array([[7.5, 2.5]]))
    ys, xs = np.nonzero(diff)
    assert ys.min() > size // 2 and xs.min() > size // 2
    # Hollow centroid square: the outline is drawn, its middle is not.
    diff = changed(centroids=np.array([[2.5, 2.5]]))
    ys, xs = np.nonzero(diff)
    assert diff.any() and not diff[96, 32]
    assert abs(ys.mean() - 96) < 1.5 and abs(xs.mean() - 32) < 1.5
    # NaN centroids (empty cells) are skipped.
    assert not changed(centroids=np.array([[np.nan, np.nan]])).any()
    # A dispatched robot gets a red ring outside its disc.
    img = render_frame(
        density, labels, positions, speeds, SIDE, size=size, dispatched=np.array([True])
    )
    diff = np.any(img != base, axis=2)
    assert diff.any() and not diff[64, 64]
    reds = img[diff].astype(int)
    assert np.any((reds[:, 0] > 180) & (reds[:, 1] < 90))


# ---------------------------------------------------------------------------
# failures, headings, bodies, sensing ranges and collisions

NEW_OPTIONS = ("failed", "headings", "radius", "ranges", "collisions", "obstacles", "area")


def _two_robots(size: int = 128):
    """A flat field with robot 0 at (2.5, 7.5) (top left) and robot 1 at (7.5, 2.5)."""
    density = np.zeros((4, 4))
    labels = np.zeros((4, 4), dtype=np.int32)
    positions = np.array([[2.5, 7.5], [7.5, 2.5]])
    speeds = np.array([1.0, 2.0])

    def draw(**kw) -> np.ndarray:
        return render_frame(density, labels, positions, speeds, SIDE, size=size, **kw)

    return draw


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.any(a != b, axis=2)


def _disc_mask(size: int, cx: float, cy: float, r: float) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size]
    return np.hypot(xs + 0.5 - cx, ys + 0.5 - cy) <= r


def _pixel_radii(mask: np.ndarray, cx: float, cy: float) -> np.ndarray:
    """Distance (px) from (cx, cy) of each True pixel's centre."""
    ys, xs = np.nonzero(mask)
    return np.hypot(xs + 0.5 - cx, ys + 0.5 - cy)


@pytest.mark.parametrize("size", [16, 64, 200, 512])
def test_new_options_left_out_give_the_same_pixels(size):
    density, labels, positions, speeds = _scene(n=9, n_robots=4)
    overlays = {
        "objects": positions[:2] + 0.5,
        "centroids": np.vstack([positions[:3] - 0.7, [[np.nan, np.nan]]]),
        "dispatched": np.array([True, False, True, False]),
        "accidents": positions[:1] + 1.0,
    }
    for extra in ({}, overlays):
        plain = render_frame(density, labels, positions, speeds, SIDE, size=size, **extra)
        nones = render_frame(
            density,
            labels,
            positions,
            speeds,
            SIDE,
            size=size,
            **extra,
            **dict.fromkeys(NEW_OPTIONS),
        )
        np.testing.assert_array_equal(plain, nones)
        # Values that draw nothing must not perturb a single pixel either.
        idle = render_frame(
            density,
            labels,
            positions,
            speeds,
            SIDE,
            size=size,
            **extra,
            failed=np.zeros(4, dtype=bool),
            radius=0.0,
            ranges=np.full(4, np.nan),
            collisions=np.zeros((0, 2), dtype=int),
        )
        np.testing.assert_array_equal(plain, idle)


def test_failed_robot_is_grey_with_a_cross_and_no_dispatch_ring():
    size = 128
    draw = _two_robots(size)
    base = draw()
    img = draw(failed=np.array([True, False]))
    diff = _changed(base, img)
    assert diff.any()
    # Only robot 0's marker (32, 32) changes; robot 1 (96, 96) is untouched.
    assert _pixel_radii(diff, 32.0, 32.0).max() < 8.0
    np.testing.assert_array_equal(img[64:, 64:], base[64:, 64:])
    r, g, b = img[32, 32].astype(int)  # the middle of the X is dark
    assert max(r, g, b) < 80
    grey = img[31, 33 + 1].astype(int)  # off the diagonals, inside the disc: grey
    assert np.ptp(grey) <= 3 and 90 < grey[0] < 170
    # Failing beats dispatched: no red ring, and no heading tick either.
    both = draw(
        failed=np.array([True, False]),
        dispatched=np.array([True, False]),
        headings=np.array([0.0, 0.0]),
    )
    np.testing.assert_array_equal(both[:64, :64], img[:64, :64])


@pytest.mark.parametrize(
    ("heading", "direction"),
    [(0.0, (1, 0)), (np.pi / 2, (0, -1)), (np.pi, (-1, 0)), (-np.pi / 2, (0, 1))],
)
def test_heading_tick_points_along_heading(heading, direction):
    size = 512  # marker radius 7.7 px, halo to 9.8 px, tick to 15.4 px
    draw = _two_robots(size)
    base = draw()
    img = draw(headings=np.array([heading, 0.0]))
    diff = _changed(base, img)
    cx = cy = 128.0  # robot 0; robot 1 is at (384, 384)
    # Beyond the disc's halo, the tick lies on the heading's side only (y up in the world).
    beyond = diff[:256, :256] & ~(_disc_mask(256, cx, cy, 11.0))
    ys, xs = np.nonzero(beyond)
    assert ys.size > 0
    along = (xs + 0.5 - cx) * direction[0] + (ys + 0.5 - cy) * direction[1]
    assert along.min() > 8.0 and along.max() < 20.0
    tip = (int(cy + 13 * direction[1]), int(cx + 13 * direction[0]))
    assert max(img[tip].astype(int)) < 80  # ink
    assert not diff[200:300, 200:300].any()  # nothing between the robots


def test_body_ring_only_when_larger_than_the_marker():
    size = 128  # 12.8 px per metre, marker radius 3 px
    draw = _two_robots(size)
    base = draw()
    np.testing.assert_array_equal(draw(radius=0.1), base)  # 1.3 px: hidden by the marker
    diff = _changed(base, draw(radius=1.0))
    radii = _pixel_radii(diff[:64, :64], 32.0, 32.0)
    assert radii.size > 0 and radii.min() > 12.8 - 3.0 and radii.max() < 12.8 + 3.0
    radii = _pixel_radii(diff[64:, 64:], 32.0, 32.0)  # robot 1, same offsets in its quadrant
    assert radii.size > 0 and radii.min() > 12.8 - 3.0 and radii.max() < 12.8 + 3.0


def test_sensing_ranges_dashed_around_live_robots_only():
    size = 128
    draw = _two_robots(size)
    base = draw()
    img = draw(ranges=np.array([2.0, np.nan]))  # 25.6 px around robot 0, none for robot 1
    diff = _changed(base, img)
    radii = _pixel_radii(diff, 32.0, 32.0)
    assert radii.size > 0 and radii.min() > 25.6 - 3.0 and radii.max() < 25.6 + 3.0
    # Dashed: walking once round the circle hits both ink/white and untouched field.
    angles = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    rows = np.clip((32.0 - 25.6 * np.sin(angles)).astype(int), 0, size - 1)
    cols = np.clip((32.0 + 25.6 * np.cos(angles)).astype(int), 0, size - 1)
    on = diff[rows, cols]
    assert 0.3 < on.mean() < 0.9
    # A scalar applies to every robot; infinite (unlimited) and failed ones are skipped.
    both = _changed(base, draw(ranges=2.0))
    assert both[64:, 64:].any() and both[:64, :64].any()
    np.testing.assert_array_equal(draw(ranges=np.array([2.0, np.inf])), img)
    failed = np.array([False, True])
    np.testing.assert_array_equal(
        draw(ranges=2.0, failed=failed), draw(ranges=np.array([2.0, np.nan]), failed=failed)
    )


def test_collision_segment_joins_the_pair():
    size = 128
    density = np.zeros((4, 4))
    labels = np.zeros((4, 4), dtype=np.int32)
    positions = np.array([[4.0, 5.0], [4.8, 5.0], [8.0, 2.0]])  # 0 and 1 overlap
    speeds = np.array([1.0, 1.5, 2.0])
    base = render_frame(density, labels, positions, speeds, SIDE, size=size)
    img = render_frame(
        density, labels, positions, speeds, SIDE, size=size, collisions=np.array([[0, 1]])
    )
    diff = _changed(base, img)
    ys, xs = np.nonzero(diff)
    # Between the two centres (51.2, 64) and (61.4, 64), plus the stroke's width.
    assert xs.min() >= 51.2 - 4 and xs.max() <= 61.4 + 4
    assert ys.min() >= 64 - 4 and ys.max() <= 64 + 4
    r, g, b = img[64, 56].astype(int)
    assert r > 180 and g < 90 and b < 90
    # Either order of a pair draws the same segment; none at all changes nothing.
    swapped = render_frame(density, labels, positions, speeds, SIDE, size=size, collisions=[[1, 0]])
    assert np.abs(swapped.astype(int) - img.astype(int)).max() <= 1
    empty = render_frame(density, labels, positions, speeds, SIDE, size=size, collisions=[])
    np.testing.assert_array_equal(empty, base)


def test_new_options_at_and_beyond_corners_do_not_crash():
    density, labels, _, _ = _scene()
    corners = np.array([[0.0, 0.0], [SIDE, SIDE], [0.0, SIDE], [SIDE, 0.0], [-3.0, SIDE + 3.0]])
    speeds = np.arange(1.0, 6.0)
    for size in (16, 33, 128):
        img = render_frame(
            density,
            labels,
            corners,
            speeds,
            SIDE,
            size=size,
            failed=np.array([True, False, False, True, False]),
            headings=np.linspace(-4.0, 4.0, 5),
            radius=2.0,
            ranges=np.array([1.0, 1e3, 0.0, 3.0, 50.0]),  # 1 km: a ring far off the frame
            collisions=np.array([[0, 1], [2, 4], [3, 4]]),
        )
        assert img.shape == (size, size, 3) and img.dtype == np.uint8
    # An empty team accepts empty and scalar options.
    img = render_frame(
        density,
        labels,
        *_empty_team(),
        SIDE,
        size=32,
        failed=np.zeros(0, dtype=bool),
        headings=np.zeros(0),
        radius=1.0,
        ranges=2.0,
        collisions=[],
    )
    np.testing.assert_array_equal(img, render_frame(density, labels, *_empty_team(), SIDE, size=32))


# ---------------------------------------------------------------------------
# obstacles, the area and nobody's cells


def test_obstacle_is_filled_dark_grey_and_outlined():
    size = 128
    density, labels, positions, speeds = _scene()
    positions = np.array([[1.0, 1.0]])
    speeds = np.array([1.0])
    square = np.array([[3.0, 3.0], [6.0, 3.0], [6.0, 6.0], [3.0, 6.0]])
    plain = render_frame(density, labels, positions, speeds, SIDE, size=size)
    img = render_frame(density, labels, positions, speeds, SIDE, size=size, obstacles=[square])
    scale = size / SIDE
    # Inside: the obstacle colour, whatever the field below.
    inner = img[round((SIDE - 5.5) * scale):round((SIDE - 3.5) * scale),
                round(3.5 * scale):round(5.5 * scale)]
    assert np.all(np.abs(inner.astype(int) - rendering._OBSTACLE.astype(int)) <= 1)
    # The outline on its edge, light against the grey.
    edge = img[round((SIDE - 4.5) * scale), round(3.0 * scale)]
    assert edge.min() > 150
    changed = _changed(img, plain)
    assert changed.any()
    # Nothing changes away from it (more than 2 px out).
    rows, cols = np.nonzero(changed)
    assert cols.min() >= 3.0 * scale - 2 and cols.max() <= 6.0 * scale + 2
    assert rows.min() >= (SIDE - 6.0) * scale - 2 and rows.max() <= (SIDE - 3.0) * scale + 2
    # The marks go over it: a robot on the obstacle still shows.
    on = render_frame(density, labels, np.array([[4.5, 4.5]]), speeds, SIDE, size=size,
                      obstacles=[square])
    assert not _close(on[round((SIDE - 4.5) * scale), round(4.5 * scale)], rendering._OBSTACLE,
                      tol=10)
    # Tuples of vertices work as well, and an obstacle past the frame does not crash.
    same = render_frame(density, labels, positions, speeds, SIDE, size=size,
                        obstacles=[tuple(map(tuple, square))])
    np.testing.assert_array_equal(same, img)
    past = np.array([[-5.0, -5.0], [2.0, -5.0], [2.0, 20.0]])
    assert render_frame(density, labels, positions, speeds, SIDE, size=33,
                        obstacles=[past, square]).shape == (33, 33, 3)


def test_land_outside_the_area_is_dark_and_the_boundary_outlined():
    size = 100
    density, labels, _, _ = _scene()
    area = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [5.0, 10.0], [0.0, 10.0]])
    plain = render_frame(density, labels, *_empty_team(), SIDE, size=size)
    img = render_frame(density, labels, *_empty_team(), SIDE, size=size, area=area)
    # The top right corner is land; the bottom left is untouched but for the outline.
    assert _close(img[2, 97], rendering._LAND, tol=1)
    np.testing.assert_array_equal(img[60:-3, 3:60], plain[60:-3, 3:60])   # off the outline
    # On the cut (x + y = 15, e.g. (7.5, 7.5) → pixel row 25, column 75): the outline.
    assert img[25, 75].min() > 150
    # The default square area outlines the frame's edge and changes nothing inside.
    square = render_frame(density, labels, *_empty_team(), SIDE, size=size,
                          area=np.array([[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE]]))
    np.testing.assert_array_equal(square[3:-3, 3:-3], plain[3:-3, 3:-3])


def test_nobody_s_cells_are_grey_without_cell_boundaries():
    n, size = 8, 64
    density, labels, _, _ = _scene(n)
    labels = labels.copy()
    labels[:2, :] = -1          # the bottom two rows of cells: nobody's
    img = render_frame(density, labels, *_empty_team(), SIDE, size=size)
    bottom = img[-14:].astype(int)
    assert np.all(bottom[..., 0] == bottom[..., 1]) and np.all(bottom[..., 1] == bottom[..., 2])
    # The boundary between robot 0's and robot 1's cells stops where nobody's cells start...
    above = labels.copy()
    above[:2] = labels[2]       # the same cells owned as the row above them: no new boundary
    owned = render_frame(density, above, *_empty_team(), SIDE, size=size)
    np.testing.assert_array_equal(img[:-16], owned[:-16])
    # ...and nothing marks the edge between the owned and the nobody's rows.
    row = img[-17].astype(int)   # the owned row just above the -1 rows
    ref = owned[-17].astype(int)
    assert np.array_equal(row, ref)


# ---------------------------------------------------------------------------
# input validation


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"labels": np.zeros((4, 4), dtype=np.int32)}, "labels"),
        ({"labels": np.zeros((8, 8))}, "labels"),
        ({"density": np.zeros(8)}, "density"),
        ({"density": np.full((8, 8), np.nan)}, "density"),
        ({"positions": np.zeros((3, 3))}, "positions"),
        ({"positions": np.array([[1.0, np.nan]] * 3)}, "positions"),
        ({"positions": np.array([[1.0, np.inf]] * 3)}, "positions"),
        ({"speeds": np.ones(2)}, "speeds"),
        ({"speeds": np.array([1.0, np.nan, 1.0])}, "speeds"),
        ({"side": 0.0}, "side"),
        ({"side": np.nan}, "side"),
        ({"size": 8}, "size"),
        ({"size": 64.0}, "size"),
        ({"objects": np.zeros((2, 3))}, "objects"),
        ({"centroids": np.zeros((2, 2))}, "centroids"),
        ({"dispatched": np.zeros(2, dtype=bool)}, "dispatched"),
        ({"accidents": np.zeros(3)}, "accidents"),
        ({"accidents": np.array([[np.nan, 1.0]])}, "accidents"),
        ({"density_max": 0.0}, "density_max"),
        ({"failed": np.zeros(2, dtype=bool)}, "failed"),
        ({"failed": np.zeros((3, 1), dtype=bool)}, "failed"),
        ({"headings": np.zeros(4)}, "headings"),
        ({"headings": np.array([0.0, np.nan, 1.0])}, "headings"),
        ({"headings": np.array([0.0, np.inf, 1.0])}, "headings"),
        ({"radius": -0.1}, "radius"),
        ({"radius": np.nan}, "radius"),
        ({"radius": np.ones(3)}, "radius"),
        ({"ranges": np.ones(2)}, "ranges"),
        ({"ranges": np.array([1.0, -1.0, 1.0])}, "ranges"),
        ({"ranges": -2.0}, "ranges"),
        ({"collisions": np.array([0, 1, 2])}, "collisions"),
        ({"collisions": np.array([[0.0, 1.0]])}, "collisions"),
        ({"collisions": np.array([[0, 3]])}, "collisions"),
        ({"collisions": np.array([[-1, 0]])}, "collisions"),
        ({"collisions": np.array([[1, 1]])}, "collisions"),
        ({"obstacles": np.zeros((3, 2))}, "obstacles"),
        ({"obstacles": [np.zeros((2, 2))]}, r"obstacles\[0\]"),
        ({"obstacles": [[(1.0, 1.0), (2.0, 1.0), (2.0, np.nan)]]}, r"obstacles\[0\]"),
        ({"area": np.zeros((2, 2))}, "area"),
        ({"area": np.array([[0.0, 0.0], [1.0, 0.0], [np.inf, 1.0]])}, "area"),
    ],
)
def test_bad_inputs_raise(kwargs, match):
    density, labels, positions, speeds = _scene()
    args = {
        "density": density,
        "labels": labels,
        "positions": positions,
        "speeds": speeds,
        "side": SIDE,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        render_frame(**args)


# ---------------------------------------------------------------------------
# GIF output


def _frames(k: int = 5, size: int = 32) -> list[np.ndarray]:
    density, labels, _, _ = _scene()
    speeds = np.array([1.0, 2.0])
    return [
        render_frame(
            density, labels, np.array([[1.0 + i, 5.0], [5.0, 1.0 + i]]), speeds, SIDE, size=size
        )
        for i in range(k)
    ]


def test_write_gif_roundtrip(tmp_path):
    frames = _frames(5, 32)
    out = write_gif(frames, tmp_path / "sub" / "ep.gif", fps=20)
    assert out == tmp_path / "sub" / "ep.gif"
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 5
        assert im.size == (32, 32)
        assert im.info.get("loop") == 0
        assert im.info.get("duration") == 50
        im.seek(2)
        # Palette quantization is lossy but must stay close to the source.
        err = np.abs(np.asarray(im.convert("RGB"), dtype=int) - frames[2].astype(int))
        assert err.mean() < 8
    assert os.listdir(tmp_path / "sub") == ["ep.gif"]  # no temp file left


def test_write_gif_is_atomic_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "ep.gif"
    write_gif(_frames(2, 16), target)
    before = target.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        write_gif(_frames(3, 16), target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["ep.gif"]


@pytest.mark.parametrize(
    ("frames", "match"),
    [
        ([], "empty"),
        ([np.zeros((16, 16, 3), np.uint8), np.zeros((16, 17, 3), np.uint8)], "frame 1"),
        ([np.zeros((16, 16, 3), np.uint8), np.zeros((16, 16, 3), np.int64)], "frame 1"),
        ([np.zeros((16, 16, 3))], "uint8"),
        ([np.zeros((16, 16), np.uint8)], r"\(H, W, 3\)"),
    ],
)
def test_write_gif_bad_frames(tmp_path, frames, match):
    with pytest.raises(ValueError, match=match):
        write_gif(frames, tmp_path / "x.gif")
    assert os.listdir(tmp_path) == []


def test_write_gif_bad_fps(tmp_path):
    with pytest.raises(ValueError, match="fps"):
        write_gif(_frames(1, 16), tmp_path / "x.gif", fps=0)


# ---------------------------------------------------------------------------
# human viewer


def test_module_import_is_headless_and_viewer_works():
    # Load the module file on its own (not via the package) in a fresh
    # interpreter, so nothing else can have pulled matplotlib in.
    code = textwrap.dedent(
        f"""
        import importlib.util, sys, warnings
        import numpy as np
        spec = importlib.util.spec_from_file_location("rendering", {str(Path(rendering.__file__))!r})
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        assert "matplotlib" not in sys.modules, "matplotlib imported at module import"
        warnings.simplefilter("ignore")
        viewer = mod.HumanViewer("test", pause=0.0)
        frame = np.zeros((32, 32, 3), np.uint8)
        assert viewer.show(frame) and viewer.show(frame + 1) and viewer.is_open
        try:
            viewer.show(np.zeros((32, 32)))
            raise SystemExit("no ValueError for a bad frame")
        except ValueError:
            pass
        viewer.close()
        assert not viewer.is_open and viewer.show(frame) is False
        print("ok")
        """
    )
    env = {**os.environ, "MPLBACKEND": "Agg"}
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok"

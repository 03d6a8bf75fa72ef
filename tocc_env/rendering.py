"""Frame rendering for the coverage-control environments.

This module holds everything that turns an environment state into pixels:

* :func:`render_frame` draws one RGB frame (risk field, generalized Voronoi
  cell boundaries, robots coloured by top speed, risk objects, cell
  centroids, dispatched robots and open accidents; optionally failed robots,
  unicycle headings, robot bodies, sensing ranges, collisions, obstacles and
  the land outside a non-square area) with numpy alone, so it is cheap enough
  to call every step and needs no display;
* :func:`speed_colors` gives the robot colours, so legends and plots made
  elsewhere match the frames;
* :func:`write_gif` writes a sequence of frames to an animated GIF atomically;
* :class:`HumanViewer` shows frames in a matplotlib window for
  ``render_mode="human"``; matplotlib is imported only when one is created.

Image convention: frames are ``(size, size, 3)`` uint8 with y pointing up,
i.e. image row 0 is ``y = side`` and column 0 is ``x = 0``.
"""

from __future__ import annotations

import operator
import os
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tocc_env._io import atomic_write

if TYPE_CHECKING:
    from typing_extensions import Self

__all__ = [
    "RISK_LUT",
    "SPEED_LUT",
    "HumanViewer",
    "render_frame",
    "speed_colors",
    "write_gif",
]


def _build_lut(anchors: Sequence[str], n: int = 256) -> np.ndarray:
    """Piecewise-linear ``(n, 3)`` uint8 colour table through evenly spaced hex anchors."""
    rgb = np.array([[int(a[i : i + 2], 16) for i in (1, 3, 5)] for a in anchors], dtype=np.float64)
    t = np.linspace(0.0, 1.0, n)
    knots = np.linspace(0.0, 1.0, len(anchors))
    lut = np.stack([np.interp(t, knots, rgb[:, c]) for c in range(3)], axis=1)
    return np.round(lut).astype(np.uint8)


# Viridis sampled at 11 evenly spaced points: perceptually uniform and
# readable in greyscale, so the risk field reads correctly without a legend.
RISK_LUT: np.ndarray = _build_lut(
    [
        "#440154", "#482475", "#414487", "#355f8d", "#2a788e", "#21918c",
        "#22a884", "#44bf70", "#7ad151", "#bddf26", "#fde725",
    ]
)  # fmt: skip

# Moreland's cool-warm ramp: none of its hues sit on the viridis path
# (purple-teal-green-yellow), so robots stay distinguishable from the field.
SPEED_LUT: np.ndarray = _build_lut(
    ["#3b4cc0", "#6f92f3", "#aac7fd", "#dddcdc", "#f7b89c", "#e7745b", "#b40426"]
)

_WHITE = np.array([255.0, 255.0, 255.0], dtype=np.float32)
_BOUNDARY = np.array([248.0, 248.0, 248.0], dtype=np.float32)
_INK = np.array([22.0, 22.0, 28.0], dtype=np.float32)
_ALERT = np.array([235.0, 30.0, 40.0], dtype=np.float32)
_OBJECT = np.array([255.0, 96.0, 200.0], dtype=np.float32)
# Darker than the speed ramp's neutral middle (#dddcdc), so a failed robot never
# reads as a mid-speed one even before its cross is noticed.
_FAILED = np.array([128.0, 128.0, 128.0], dtype=np.float32)
# The world's walls: obstacles dark grey, the land outside the area darker and greener, both
# outlined in a light grey that reads against the dark end of viridis.
_OBSTACLE = np.array([78.0, 78.0, 84.0], dtype=np.float32)
_LAND = np.array([40.0, 46.0, 38.0], dtype=np.float32)
_WALL = np.array([214.0, 214.0, 220.0], dtype=np.float32)

_MIN_SIZE = 16


# ---------------------------------------------------------------------------
# input validation


def _points(name: str, value: Any, n: int | None = None, *, allow_nan: bool = False) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (K, 2), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} must have shape ({n}, 2) to match positions, got {arr.shape}")
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _per_robot_flags(name: str, value: Any, n: int) -> np.ndarray:
    flags = np.asarray(value)
    if flags.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) to match positions, got {flags.shape}")
    return flags.astype(bool)


def _check_headings(value: Any, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"headings must have shape ({n},) to match positions, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"headings must be finite (radians), got {arr[~np.isfinite(arr)][0]}")
    return arr


def _check_radius(value: Any) -> float:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 0 or not np.isfinite(arr) or arr < 0.0:
        raise ValueError(f"radius must be a finite number >= 0 (m), got {value!r}")
    return float(arr)


def _check_ranges(value: Any, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise ValueError(
            f"ranges must be a scalar or have shape ({n},) to match positions, got {arr.shape}"
        )
    # Non-finite entries mean "no range" (e.g. unlimited sensing) and are skipped, but a
    # finite negative radius is a caller's bug, not something to hide.
    bad = np.isfinite(arr) & (arr < 0.0)
    if np.any(bad):
        raise ValueError(f"ranges must be >= 0 where finite (m), got {arr[bad][0]}")
    return arr


def _check_collisions(value: Any, n: int) -> np.ndarray:
    pairs = np.asarray(value)
    if pairs.ndim == 1 and pairs.size == 0:
        pairs = pairs.reshape(0, 2)
    if pairs.ndim != 2 or pairs.shape[1] != 2:
        raise ValueError(f"collisions must have shape (K, 2), got {pairs.shape}")
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.intp)
    if pairs.dtype.kind not in "iu":
        raise ValueError(
            f"collisions must be an integer array of robot indices, got dtype {pairs.dtype}"
        )
    # Negative indices are refused rather than wrapped: -1 is a common "none" sentinel.
    bad = (pairs < 0) | (pairs >= n)
    if np.any(bad):
        raise ValueError(
            f"collisions must hold robot indices in 0..{n - 1} (N = {n} positions), "
            f"got {pairs[bad][0]}"
        )
    same = pairs[:, 0] == pairs[:, 1]
    if np.any(same):
        raise ValueError(
            f"collisions must pair two different robots, got {pairs[same][0].tolist()}"
        )
    return pairs.astype(np.intp)


def _check_polygons(name: str, value: Any) -> tuple[tuple[tuple[float, float], ...], ...]:
    """Obstacles as a tuple of vertex tuples (hashable, for the cached rasterization)."""
    if isinstance(value, np.ndarray) and value.ndim == 2:
        raise ValueError(f"{name} must be a sequence of (K, 2) vertex arrays, one per polygon, "
                         f"got one array of shape {value.shape}")
    out = []
    for k, poly in enumerate(value):
        out.append(_check_polygon(f"{name}[{k}]", poly))
    return tuple(out)


def _check_polygon(name: str, value: Any) -> tuple[tuple[float, float], ...]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
        raise ValueError(f"{name} must be (K, 2) vertices with K >= 3, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return tuple((float(x), float(y)) for x, y in arr)


def _check_size(size: Any) -> int:
    try:
        pixels = operator.index(size)  # rejects floats such as 512.0 rather than truncating
    except TypeError:
        raise ValueError(f"size must be an integer, got {size!r}") from None
    if pixels < _MIN_SIZE:
        raise ValueError(f"size must be >= {_MIN_SIZE}, got {pixels}")
    return pixels


# ---------------------------------------------------------------------------
# colours


def speed_colors(
    speeds: np.ndarray, *, vmin: float | None = None, vmax: float | None = None
) -> np.ndarray:
    """Colour of each robot on the cool (slowest) to warm (fastest) ramp.

    ``vmin``/``vmax`` default to the team's slowest and fastest speed, so the
    extremes of any team always get the extreme colours; pass them explicitly
    to keep colours fixed across teams.  A team whose robots all share one
    speed gets the neutral middle colour.  Returns ``(N, 3)`` uint8.
    """
    s = np.asarray(speeds, dtype=np.float64)
    if s.ndim != 1:
        raise ValueError(f"speeds must have shape (N,), got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("speeds must be finite")
    if s.size == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    lo = float(s.min()) if vmin is None else float(vmin)
    hi = float(s.max()) if vmax is None else float(vmax)
    if hi > lo:
        t = np.clip((s - lo) / (hi - lo), 0.0, 1.0)
    else:
        t = np.full(s.shape, 0.5)
    return SPEED_LUT[np.round(t * (len(SPEED_LUT) - 1)).astype(np.intp)]


@lru_cache(maxsize=16)
def _upsample_index(n_rows: int, n_cols: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid row/column sampled by each image row/column (nearest, y flipped)."""
    pix = np.arange(size)
    # Pixel centres: x = (c + .5) side/size, y = (size - r - .5) side/size.
    cols = ((2 * pix + 1) * n_cols) // (2 * size)
    rows = ((2 * (size - pix) - 1) * n_rows) // (2 * size)
    cols.setflags(write=False)
    rows.setflags(write=False)
    return rows, cols


# ---------------------------------------------------------------------------
# anti-aliased shape rasterization on small bounding boxes
#
# Every shape is described by a distance field over its bounding box; the
# coverage of a stroke of half-width w is clip(w - dist + 0.5, 0, 1), which
# gives one pixel of anti-aliasing for the price of a subtraction.


def _box(canvas: np.ndarray, px: float, py: float, extent: float, extent_y: float | None = None):
    size_y, size_x = canvas.shape[:2]
    if extent_y is None:
        extent_y = extent
    x0 = max(0, int(np.floor(px - extent)))
    x1 = min(size_x, int(np.ceil(px + extent)) + 1)
    y0 = max(0, int(np.floor(py - extent_y)))
    y1 = min(size_y, int(np.ceil(py + extent_y)) + 1)
    if x0 >= x1 or y0 >= y1:
        return None
    dx = (np.arange(x0, x1, dtype=np.float32) + 0.5 - px)[None, :]
    dy = (np.arange(y0, y1, dtype=np.float32) + 0.5 - py)[:, None]
    return (slice(y0, y1), slice(x0, x1)), dx, dy


def _blend(region: np.ndarray, coverage: np.ndarray, color: np.ndarray) -> None:
    a = np.clip(coverage, 0.0, 1.0)
    region += a[..., None] * (color - region)


def _layers(canvas: np.ndarray, sl, dist: np.ndarray, layers) -> None:
    """Paint nested strokes around one distance field, outermost first.

    The uint8 canvas is lifted to float only inside the bounding box, which
    keeps the full-frame passes in cheap uint8 arithmetic.
    """
    region = canvas[sl].astype(np.float32)
    for half_width, color in layers:
        _blend(region, half_width + 0.5 - dist, color)
    canvas[sl] = np.clip(region + 0.5, 0.0, 255.0).astype(np.uint8)


def _disc(canvas, px, py, layers) -> None:
    hit = _box(canvas, px, py, layers[0][0] + 1.0)
    if hit is None:
        return
    sl, dx, dy = hit
    _layers(canvas, sl, np.sqrt(dx * dx + dy * dy), layers)


def _ring(canvas, px, py, radius, layers) -> None:
    hit = _box(canvas, px, py, radius + layers[0][0] + 1.0)
    if hit is None:
        return
    sl, dx, dy = hit
    _layers(canvas, sl, np.abs(np.sqrt(dx * dx + dy * dy) - radius), layers)


def _sparse_ring(canvas, px, py, radius, layers, *, dash: float | None = None) -> None:
    """A ring evaluated only on the pixels it covers, optionally dashed every ``dash`` px.

    Sensing ranges can span much of the frame, so their bounding box is mostly
    empty: the squared distance (no sqrt) picks out the thin annulus, and the
    sqrt, arctan2 and blending then run on a few thousand pixels instead of
    the whole box.
    """
    # Python floats keep the arithmetic in float32 (numpy scalars would promote it on NumPy 2).
    px, py, radius = float(px), float(py), float(radius)
    # Coverage is zero from w + 0.5 px off the circle, so nothing wider needs a look.
    reach = layers[0][0] + 0.5
    hit = _box(canvas, px, py, radius + reach + 0.5)
    if hit is None:
        return
    (sy, sx), dx, dy = hit
    d2 = dx * dx + dy * dy
    inner = max(radius - reach, 0.0)
    # flatnonzero is several times faster than a 2-D nonzero.
    near = np.flatnonzero((d2 >= inner * inner) & (d2 <= (radius + reach) ** 2))
    if near.size == 0:
        return
    width = d2.shape[1]
    iy = near // width
    ix = near - iy * width
    ddx, ddy = dx[0, ix], dy[iy, 0]
    dist = np.abs(np.sqrt(d2.ravel()[near]) - radius)
    if dash is not None and radius > 0.0:
        # A whole number of periods per turn, so no short dash at the arctan2 seam.
        n_dash = max(6, round(2.0 * np.pi * radius / dash))
        period = 2.0 * np.pi * radius / n_dash
        turns = np.arctan2(ddy, ddx) * np.float32(n_dash / (2.0 * np.pi))
        # Along-arc distance past the end of the nearest dash (half on, half off);
        # taking the max with the radial distance caps the dashes like _cross's arms.
        off = (np.abs(turns - np.floor(turns) - 0.5) - 0.25) * np.float32(period)
        dist = np.maximum(dist, off)
    flat = canvas.reshape(-1, 3)  # a view: the canvas is always C-contiguous
    at = near + iy * (canvas.shape[1] - width) + (sy.start * canvas.shape[1] + sx.start)
    # Channels first: broadcasting over a trailing axis of 3 runs numpy's inner
    # loop three elements at a time, several times slower than three long rows.
    region = np.ascontiguousarray(flat.take(at, axis=0).T, dtype=np.float32)
    for half_width, color in layers:
        region += np.clip(half_width + 0.5 - dist, 0.0, 1.0) * (color[:, None] - region)
    flat[at] = np.clip(region + 0.5, 0.0, 255.0).astype(np.uint8).T


def _segment(canvas, x0, y0, x1, y1, layers) -> None:
    """A round-capped stroke from ``(x0, y0)`` to ``(x1, y1)``."""
    pad = layers[0][0] + 1.0
    # Python floats: numpy float64 scalars would promote the float32 field on NumPy 2.
    hx, hy = 0.5 * float(x1 - x0), 0.5 * float(y1 - y0)
    hit = _box(canvas, float(x0) + hx, float(y0) + hy, abs(hx) + pad, abs(hy) + pad)
    if hit is None:
        return
    sl, dx, dy = hit  # relative to the midpoint, so the segment is t·(hx, hy), |t| <= 1
    length2 = hx * hx + hy * hy
    if length2 > 0.0:
        t = np.clip((dx * hx + dy * hy) * np.float32(1.0 / length2), -1.0, 1.0)
        ex, ey = dx - t * hx, dy - t * hy
    else:  # both ends coincide: a dot
        ex, ey = dx, dy
    _layers(canvas, sl, np.sqrt(ex * ex + ey * ey), layers)


def _square(canvas, px, py, half_side, layers) -> None:
    hit = _box(canvas, px, py, half_side + layers[0][0] + 1.0)
    if hit is None:
        return
    sl, dx, dy = hit
    _layers(canvas, sl, np.abs(np.maximum(np.abs(dx), np.abs(dy)) - half_side), layers)


def _polygon_field(poly: np.ndarray, x0: int, x1: int, y0: int, y1: int) -> np.ndarray:
    """Signed distance (px) from the pixel centres of rows y0:y1, columns x0:x1 to the polygon
    ``poly`` (K, 2) in pixel coordinates: negative inside, positive outside (even-odd rule)."""
    xs = np.arange(x0, x1, dtype=np.float64)[None, :] + 0.5
    ys = np.arange(y0, y1, dtype=np.float64)[:, None] + 0.5
    best = np.full((y1 - y0, x1 - x0), np.inf)
    inside = np.zeros((y1 - y0, x1 - x0), dtype=bool)
    nxt = np.roll(poly, -1, axis=0)
    for (ax, ay), (bx, by) in zip(poly, nxt):
        ex, ey = bx - ax, by - ay
        length2 = ex * ex + ey * ey
        t = np.clip(((xs - ax) * ex + (ys - ay) * ey) / length2, 0.0, 1.0) if length2 > 0 else 0.0
        dx, dy = xs - ax - t * ex, ys - ay - t * ey
        np.minimum(best, dx * dx + dy * dy, out=best)
        if ay != by:   # a crossing of the ray to +x from each pixel centre
            up = (ay <= ys) != (by <= ys)
            hit = xs < ax + (ys - ay) * (ex / ey)
            inside ^= up & hit
    dist = np.sqrt(best)
    return np.where(inside, -dist, dist)


@lru_cache(maxsize=32)
def _world_layers(obstacles, area, side: float, size: int, unit: float):
    """The static wall layers of a world at one frame size: a list of (flat indices of the
    pixels covered whole, flat indices of those covered in part, their coverage (float32),
    colour), fill then outline, land first (cached: worlds are static)."""
    scale = size / side
    out = []
    outline = 0.9 * unit

    def to_px(poly):
        p = np.asarray(poly, dtype=np.float64)
        return np.stack([p[:, 0] * scale, (side - p[:, 1]) * scale], axis=1)

    def paint(fill, edge, sl, fill_color):
        (ys, xs) = sl
        index = (np.arange(ys.start, ys.stop)[:, None] * size
                 + np.arange(xs.start, xs.stop)[None, :])
        for cover, color in ((fill, fill_color), (edge, _WALL)):
            solid = cover >= 1.0
            part = (cover > 0.0) & ~solid
            out.append((index[solid], index[part], cover[part].astype(np.float32), color))

    if area is not None:
        dist = _polygon_field(to_px(area), 0, size, 0, size)
        paint(np.clip(dist + 0.5, 0.0, 1.0), np.clip(outline + 0.5 - np.abs(dist), 0.0, 1.0),
              (slice(0, size), slice(0, size)), _LAND)
    for poly in obstacles:
        p = to_px(poly)
        pad = outline + 2.0
        x0 = max(0, int(np.floor(p[:, 0].min() - pad)))
        x1 = min(size, int(np.ceil(p[:, 0].max() + pad)) + 1)
        y0 = max(0, int(np.floor(p[:, 1].min() - pad)))
        y1 = min(size, int(np.ceil(p[:, 1].max() + pad)) + 1)
        if x0 >= x1 or y0 >= y1:
            continue
        dist = _polygon_field(p, x0, x1, y0, y1)
        paint(np.clip(0.5 - dist, 0.0, 1.0), np.clip(outline + 0.5 - np.abs(dist), 0.0, 1.0),
              (slice(y0, y1), slice(x0, x1)), _OBSTACLE)
    return out


def _draw_world(canvas: np.ndarray, layers) -> None:
    """Paint :func:`_world_layers`: the pixels a layer covers whole take its colour, the
    others (its anti-aliased rim) blend toward it."""
    flat = canvas.reshape(-1, 3)
    for solid, at, cover, color in layers:
        flat[solid] = color.astype(np.uint8)
        region = flat[at].astype(np.float32)
        region += cover[:, None] * (color - region)
        flat[at] = np.clip(region + 0.5, 0.0, 255.0).astype(np.uint8)


def _cross(canvas, px, py, arm, layers, *, diagonal: bool) -> None:
    pad = layers[0][0]
    hit = _box(canvas, px, py, arm + pad + 1.0)
    if hit is None:
        return
    sl, dx, dy = hit
    if diagonal:  # an X: distance to the two diagonals
        dist = np.minimum(np.abs(dx - dy), np.abs(dx + dy)) * np.float32(np.sqrt(0.5))
    else:  # a +: distance to the two axes
        dist = np.minimum(np.abs(dx), np.abs(dy))
    # Capping by the square of half-side `arm` ends the arms with the same
    # halo as their sides, so the tips stay legible on any background.
    dist = np.maximum(dist, np.maximum(np.abs(dx), np.abs(dy)) - arm)
    _layers(canvas, sl, dist, layers)


# ---------------------------------------------------------------------------
# public API


def render_frame(
    density: np.ndarray,
    labels: np.ndarray,
    positions: np.ndarray,
    speeds: np.ndarray,
    side: float,
    *,
    objects: np.ndarray | None = None,
    centroids: np.ndarray | None = None,
    dispatched: np.ndarray | None = None,
    accidents: np.ndarray | None = None,
    size: int = 512,
    density_max: float | None = None,
    failed: np.ndarray | None = None,
    headings: np.ndarray | None = None,
    radius: float | None = None,
    ranges: np.ndarray | float | None = None,
    collisions: np.ndarray | None = None,
    obstacles: Sequence[np.ndarray] | None = None,
    area: np.ndarray | None = None,
) -> np.ndarray:
    """Draw one frame of the coverage scene as a ``(size, size, 3)`` uint8 image.

    Parameters
    ----------
    density
        ``(n, n)`` risk density, indexed ``density[iy, ix]`` with cell centres
        at ``((ix + .5) h, (iy + .5) h)``, ``h = side / n``.
    labels
        ``(n, n)`` owner robot of each grid cell (same indexing); boundaries
        are drawn wherever neighbouring pixels have different owners.  A label
        of −1 (a cell outside free space, or in a piece of it no robot can
        reach) is nobody's: it is drawn in grey, its risk colour desaturated,
        with no cell boundary around it.
    positions, speeds
        ``(N, 2)`` robot positions in metres and ``(N,)`` top speeds; robots
        are discs coloured slowest (blue) to fastest (red), see :func:`speed_colors`.
    side
        Side of the square area in metres.
    objects
        ``(M, 2)`` centres of the moving risk objects, drawn as magenta rings.
    centroids
        ``(N, 2)`` cell centroids, drawn as small hollow squares; rows with
        non-finite values (e.g. robots with an empty cell) are skipped.
    dispatched
        ``(N,)`` bool; dispatched robots get a red ring around them.
    accidents
        ``(K, 2)`` open accident sites, drawn as red X marks.
    size
        Output side in pixels (>= 16).
    density_max
        Top of the colour scale; defaults to ``density.max()``.  Values above
        it saturate, values below zero clip to the bottom colour.
    failed
        ``(N,)`` bool; failed robots are drawn as grey discs with a dark X,
        without a dispatched ring, heading tick or sensing range.
    headings
        ``(N,)`` unicycle headings in radians (counter-clockwise from +x);
        each live robot gets a tick from its centre out to twice its marker radius.
    radius
        The robots' physical radius in metres; when it is larger on screen
        than the marker, a thin ring of that radius shows each robot's body.
    ranges
        Sensing radius in metres, ``(N,)`` or one for all; drawn as a dashed
        ring around each live robot.  Non-finite entries are skipped.
    collisions
        ``(K, 2)`` int pairs of robot indices currently overlapping, joined
        by a red segment drawn over the robots.
    obstacles
        The obstacles, a sequence of ``(K, 2)`` vertex arrays in metres, drawn
        filled dark grey with a light outline, under every mark.
    area
        ``(K, 2)`` vertices of the outer boundary of the free space; the land
        outside it is drawn dark and the boundary outlined.

    All seven are drawn only when given: leaving them ``None`` gives exactly
    the frame drawn without them.  The walls' pixels are computed once per
    world and frame size (cached).
    """
    size = _check_size(size)
    side = float(side)
    if not np.isfinite(side) or side <= 0.0:
        raise ValueError(f"side must be a positive finite number, got {side}")

    dens = np.asarray(density, dtype=np.float64)
    if dens.ndim != 2 or dens.shape[0] == 0 or dens.shape[1] == 0:
        raise ValueError(f"density must be a non-empty 2-D array (n, n), got {dens.shape}")
    if not np.all(np.isfinite(dens)):
        raise ValueError("density must be finite")
    lab = np.asarray(labels)
    if lab.shape != dens.shape:
        raise ValueError(
            f"labels must have the same shape as density {dens.shape}, got {lab.shape}"
        )
    if lab.dtype.kind not in "iub":
        raise ValueError(f"labels must be an integer array, got dtype {lab.dtype}")

    pos = _points("positions", positions)
    n_robots = pos.shape[0]
    spd = np.asarray(speeds, dtype=np.float64)
    if spd.shape != (n_robots,):
        raise ValueError(
            f"speeds must have shape ({n_robots},) to match positions, got {spd.shape}"
        )
    colors = speed_colors(spd).astype(np.float32)

    obj = None if objects is None else _points("objects", objects)
    cen = None if centroids is None else _points("centroids", centroids, n_robots, allow_nan=True)
    acc = None if accidents is None else _points("accidents", accidents)
    no_flags = np.zeros(n_robots, dtype=bool)
    disp = no_flags if dispatched is None else _per_robot_flags("dispatched", dispatched, n_robots)
    dead = no_flags if failed is None else _per_robot_flags("failed", failed, n_robots)
    head = None if headings is None else _check_headings(headings, n_robots)
    body = None if radius is None else _check_radius(radius)
    sense = None if ranges is None else _check_ranges(ranges, n_robots)
    hits = None if collisions is None else _check_collisions(collisions, n_robots)
    walls = () if obstacles is None else _check_polygons("obstacles", obstacles)
    outer = None if area is None else _check_polygon("area", area)

    if density_max is None:
        top = float(dens.max())
    else:
        top = float(density_max)
        if not np.isfinite(top) or top <= 0.0:
            raise ValueError(f"density_max must be a positive finite number, got {density_max}")
    if top <= 0.0:
        top = 1.0  # an all-zero field draws as the bottom colour rather than dividing by 0

    # Colour on the coarse grid first, then upsample with two axis-wise takes:
    # the LUT lookup touches n² cells instead of size² pixels, and take() is
    # several times faster than 2-D fancy indexing.
    lut_top = len(RISK_LUT) - 1
    idx = np.clip(dens * (lut_top / top), 0.0, lut_top).astype(np.intp)
    rows, cols = _upsample_index(dens.shape[0], dens.shape[1], size)
    colored = RISK_LUT[idx]
    nobody = lab < 0
    if nobody.any():   # nobody's cells: their risk colour in grey, lifted toward mid-grey
        lum = colored[nobody].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        colored[nobody] = np.clip(0.5 * lum + 110.0 + 0.5, 0.0, 255.0).astype(np.uint8)[:, None]
    canvas = colored.take(rows, axis=0).take(cols, axis=1)

    # Boundaries on the upsampled labels so they sit exactly on grid-cell edges.
    lab_up = lab.take(rows, axis=0).take(cols, axis=1)
    edge = np.zeros((size, size), dtype=bool)
    if nobody.any():   # only between two robots' cells
        owned = lab_up >= 0
        edge[:, :-1] = (lab_up[:, :-1] != lab_up[:, 1:]) & owned[:, :-1] & owned[:, 1:]
        edge[:-1, :] |= (lab_up[:-1, :] != lab_up[1:, :]) & owned[:-1, :] & owned[1:, :]
    else:
        edge[:, :-1] = lab_up[:, :-1] != lab_up[:, 1:]
        edge[:-1, :] |= lab_up[:-1, :] != lab_up[1:, :]
    # flatnonzero is ~10x faster than a 2-D nonzero on a mostly-False mask.
    flat = canvas.reshape(-1, 3)
    at = np.flatnonzero(edge)
    under = flat[at].astype(np.float32)
    flat[at] = (under + 0.9 * (_BOUNDARY - under) + 0.5).astype(np.uint8)

    scale = size / side

    def to_px(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return p[:, 0] * scale, (side - p[:, 1]) * scale

    # Stroke widths scale with the image but never drop below a visible pixel.
    unit = max(1.0, size / 512.0)
    robot_r = max(3.0, 0.015 * size)

    px, py = to_px(pos)

    # The walls over the field and the cells, under every mark.
    if walls or outer is not None:
        _draw_world(canvas, _world_layers(walls, outer, side, size, unit))

    # Sensing rings go first: they are large and faint, and must not hide any mark.
    if sense is not None:
        layers = ((1.2 * unit, _INK), (0.5 * unit, _WHITE))
        for k in np.flatnonzero(np.isfinite(sense) & (sense > 0.0) & ~dead):
            # 12 px periods leave a clear 2.6 px gap once both dash ends' halos are in.
            _sparse_ring(canvas, px[k], py[k], sense[k] * scale, layers, dash=12.0 * unit)

    if obj is not None:
        ring_r = max(4.0, 0.028 * size)
        layers = ((1.6 * unit, _INK), (0.8 * unit, _OBJECT))
        for x, y in zip(*to_px(obj)):
            _ring(canvas, x, y, ring_r, layers)
            _cross(canvas, x, y, 0.35 * ring_r, layers, diagonal=False)

    if cen is not None:
        half = max(3.0, 0.008 * size)
        layers = ((1.4 * unit, _INK), (0.6 * unit, _WHITE))
        ok = np.all(np.isfinite(cen), axis=1)
        for x, y in zip(*to_px(cen[ok])):
            _square(canvas, x, y, half, layers)

    if acc is not None:
        arm = max(4.0, 0.02 * size)
        layers = ((2.3 * unit, _INK), (1.3 * unit, _ALERT))
        for x, y in zip(*to_px(acc)):
            _cross(canvas, x, y, arm, layers, diagonal=True)

    # Bodies under all markers, so a ring never hides a neighbour's disc; a body
    # smaller than the marker would be covered by it anyway.
    if body is not None and body * scale > robot_r:
        layers = ((1.1 * unit, _WHITE), (0.5 * unit, _INK))
        for x, y in zip(px, py):
            _sparse_ring(canvas, x, y, body * scale, layers)

    outline = 1.3 * unit
    tick_layers = ((1.7 * unit, _WHITE), (0.9 * unit, _INK))
    cross_layers = ((0.9 * unit, _INK),)
    for k, (x, y, color) in enumerate(zip(px, py, colors)):
        layers: list[tuple[float, np.ndarray]] = []
        if disp[k] and not dead[k]:
            layers += [
                (robot_r + outline + 3.6 * unit, _WHITE),
                (robot_r + outline + 2.6 * unit, _ALERT),
            ]
        layers += [
            (robot_r + outline + 0.8 * unit, _WHITE),
            (robot_r + outline, _INK),
            (robot_r, _FAILED if dead[k] else color),
        ]
        _disc(canvas, x, y, layers)
        if dead[k]:
            # 0.55 r keeps the X's tips (at 0.78 r from the centre) inside the disc.
            _cross(canvas, x, y, 0.55 * robot_r, cross_layers, diagonal=True)
        elif head is not None:
            # Image rows grow downwards, hence the minus on the y component.
            tip = 2.0 * robot_r
            tip_x, tip_y = x + tip * np.cos(head[k]), y - tip * np.sin(head[k])
            _segment(canvas, x, y, tip_x, tip_y, tick_layers)

    # Over the robots: the pair overlaps, so the segment lies mostly on their discs.
    if hits is not None:
        layers = ((2.3 * unit, _INK), (1.3 * unit, _ALERT))
        for i, j in hits:
            _segment(canvas, px[i], py[i], px[j], py[j], layers)

    return canvas


def write_gif(frames: Sequence[np.ndarray], path: str | os.PathLike[str], fps: float = 20) -> Path:
    """Write ``frames`` (``(H, W, 3)`` uint8 each) as a looping GIF; return the path.

    The file is written to a temporary file in the target folder and moved
    into place with :func:`os.replace`, so readers never see a partial GIF.
    GIF timing has 10 ms resolution, and Pillow merges consecutive identical
    frames into one longer frame (total duration is preserved).
    """
    from PIL import Image

    frames = list(frames)
    if not frames:
        raise ValueError("frames must not be empty")
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0.0:
        raise ValueError(f"fps must be a positive finite number, got {fps}")
    first = np.asarray(frames[0])
    if first.dtype != np.uint8 or first.ndim != 3 or first.shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) uint8, frame 0 is {first.shape} {first.dtype}")
    arrays = []
    for i, frame in enumerate(frames):
        arr = np.asarray(frame)
        if arr.shape != first.shape or arr.dtype != first.dtype:
            raise ValueError(
                f"frames must share one shape and dtype: frame 0 is {first.shape} {first.dtype}, "
                f"frame {i} is {arr.shape} {arr.dtype}"
            )
        arrays.append(np.ascontiguousarray(arr))

    path = Path(path)
    images = [Image.fromarray(a) for a in arrays]
    with atomic_write(path, "wb") as fh:
        images[0].save(fh, format="GIF", save_all=True, append_images=images[1:],
                       duration=max(10, round(1000.0 / fps)), loop=0)
    return path


class HumanViewer:
    """A matplotlib window that shows frames as they come (``render_mode="human"``).

    matplotlib is imported here rather than at module level so headless
    training never pays for it.  Closing the window is honoured: later
    :meth:`show` calls return ``False`` and draw nothing.
    """

    def __init__(self, title: str = "tocc_env", *, pause: float = 1e-3) -> None:
        import matplotlib.pyplot as plt

        self._plt = plt
        # plt.pause(0) means "run the event loop forever" on several backends.
        self._pause = max(float(pause), 1e-3)
        plt.ion()
        self._fig, self._ax = plt.subplots(figsize=(6, 6))
        if self._fig.canvas.manager is not None:
            self._fig.canvas.manager.set_window_title(title)
        self._ax.set_axis_off()
        self._fig.subplots_adjust(0, 0, 1, 1)
        self._image = None
        self._closed = False

    @property
    def is_open(self) -> bool:
        return not self._closed and self._plt.fignum_exists(self._fig.number)

    def show(self, frame: np.ndarray) -> bool:
        """Display ``frame`` (``(H, W, 3)`` uint8); return whether the window is still open."""
        arr = np.asarray(frame)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"frame must be (H, W, 3) uint8, got {arr.shape} {arr.dtype}")
        if not self.is_open:
            return False
        if self._image is None or self._image.get_array().shape != arr.shape:
            self._ax.clear()
            self._ax.set_axis_off()
            self._image = self._ax.imshow(arr, interpolation="nearest")
        else:
            self._image.set_data(arr)
        self._fig.canvas.draw_idle()
        self._plt.pause(self._pause)
        return True

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._plt.close(self._fig)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

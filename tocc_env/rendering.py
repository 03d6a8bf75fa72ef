"""Frame rendering for the coverage-control environments.

This module holds everything that turns an environment state into pixels:

* :func:`render_frame` draws one RGB frame (risk field, generalized Voronoi
  cell boundaries, robots coloured by top speed, risk objects, cell
  centroids, dispatched robots and open accidents) with numpy alone, so it is
  cheap enough to call every step and needs no display;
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


def _box(canvas: np.ndarray, px: float, py: float, extent: float):
    size_y, size_x = canvas.shape[:2]
    x0 = max(0, int(np.floor(px - extent)))
    x1 = min(size_x, int(np.ceil(px + extent)) + 1)
    y0 = max(0, int(np.floor(py - extent)))
    y1 = min(size_y, int(np.ceil(py + extent)) + 1)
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


def _square(canvas, px, py, half_side, layers) -> None:
    hit = _box(canvas, px, py, half_side + layers[0][0] + 1.0)
    if hit is None:
        return
    sl, dx, dy = hit
    _layers(canvas, sl, np.abs(np.maximum(np.abs(dx), np.abs(dy)) - half_side), layers)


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
) -> np.ndarray:
    """Draw one frame of the coverage scene as a ``(size, size, 3)`` uint8 image.

    Parameters
    ----------
    density
        ``(n, n)`` risk density, indexed ``density[iy, ix]`` with cell centres
        at ``((ix + .5) h, (iy + .5) h)``, ``h = side / n``.
    labels
        ``(n, n)`` owner robot of each grid cell (same indexing); boundaries
        are drawn wherever neighbouring pixels have different owners.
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
    if dispatched is None:
        disp = np.zeros(n_robots, dtype=bool)
    else:
        disp = np.asarray(dispatched)
        if disp.shape != (n_robots,):
            raise ValueError(
                f"dispatched must have shape ({n_robots},) to match positions, got {disp.shape}"
            )
        disp = disp.astype(bool)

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
    canvas = RISK_LUT[idx].take(rows, axis=0).take(cols, axis=1)

    # Boundaries on the upsampled labels so they sit exactly on grid-cell edges.
    lab_up = lab.take(rows, axis=0).take(cols, axis=1)
    edge = np.zeros((size, size), dtype=bool)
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

    outline = 1.3 * unit
    for (x, y), color, alert in zip(zip(*to_px(pos)), colors, disp):
        layers: list[tuple[float, np.ndarray]] = []
        if alert:
            layers += [
                (robot_r + outline + 3.6 * unit, _WHITE),
                (robot_r + outline + 2.6 * unit, _ALERT),
            ]
        layers += [
            (robot_r + outline + 0.8 * unit, _WHITE),
            (robot_r + outline, _INK),
            (robot_r, color),
        ]
        _disc(canvas, x, y, layers)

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

"""The time-varying risk density ψ(q, t) = φ + Σ_j A_j exp(−‖q − m_j(t)‖² / 2σ_j²) (+ S(q)).

``RiskField`` evaluates ψ on the midpoint grid (separable Gaussians: two 1-D exponentials and an
outer product per object), pointwise, and samples points from ψ exactly (for accidents). A map's
static layer S (risk zones and a risk raster) is added on top, and in a world with obstacles ψ is
exactly zero outside the free space (:class:`~tocc_env.geometry.FreeSpace`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numba import njit, prange
from shapely.geometry import Polygon, box
from shapely.geometry.polygon import orient

from tocc_env._validation import check_keys, finite_float, positive_float
from tocc_env.paths import Path, path_from_dict, path_to_dict


@dataclass(frozen=True)
class RiskObject:
    """A moving object adding ``amplitude·exp(−‖q − m(t)‖² / (2 sigma²))`` to the risk density."""

    amplitude: float
    sigma: float
    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", finite_float(self.amplitude, "object amplitude", minimum=0.0))
        object.__setattr__(self, "sigma", positive_float(self.sigma, "object sigma"))
        if isinstance(self.path, dict):
            object.__setattr__(self, "path", path_from_dict(self.path))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RiskObject:
        check_keys(data, ("amplitude", "sigma", "path"), "object")
        missing = {"amplitude", "sigma", "path"} - set(data)
        if missing:
            raise ValueError(f"object is missing {sorted(missing)}")
        return cls(data["amplitude"], data["sigma"], path_from_dict(data["path"]))

    def to_dict(self) -> dict[str, Any]:
        return {"amplitude": self.amplitude, "sigma": self.sigma, "path": path_to_dict(self.path)}


@njit(cache=True)
def _separable_grid(axis, centers, amplitudes, inv_two_sigma2, base, out):
    # exp(-k‖q-m‖²) = exp(-k dx²)·exp(-k dy²): 2n exponentials per object instead of n².
    n, m = axis.size, amplitudes.size
    gx = np.empty((m, n))
    gy = np.empty((m, n))
    for j in range(m):
        if centers[j, 0] == centers[j, 1]:
            # On the diagonal (the paper's second object, always) both axes see the same
            # arguments, so the same exp bits: half the exponentials, nothing changes.
            for i in range(n):
                e = np.exp(-inv_two_sigma2[j] * (axis[i] - centers[j, 0]) ** 2)
                gx[j, i] = e
                gy[j, i] = amplitudes[j] * e
        else:
            for i in range(n):
                gx[j, i] = np.exp(-inv_two_sigma2[j] * (axis[i] - centers[j, 0]) ** 2)
                gy[j, i] = amplitudes[j] * np.exp(-inv_two_sigma2[j] * (axis[i] - centers[j, 1]) ** 2)
    # Each cell is ((base + p0) + p1) + p2 …, in that order (bit-identical to one pass per
    # object), but two objects go per pass over a row: the first pass writes base + p0 + p1, so
    # for m ≤ 2 the row is written once. (One pass with the object loop innermost is 3x slower:
    # LLVM then does not vectorise over ix.)
    for iy in range(n):
        row = out[iy]
        if m == 0:
            row[:] = base
        elif m == 1:
            a = gy[0, iy]
            for ix in range(n):
                row[ix] = base + a * gx[0, ix]
        else:
            a, b = gy[0, iy], gy[1, iy]
            for ix in range(n):
                row[ix] = (base + a * gx[0, ix]) + b * gx[1, ix]
        for j in range(2, m - 1, 2):
            a, b = gy[j, iy], gy[j + 1, iy]
            for ix in range(n):
                row[ix] = (row[ix] + a * gx[j, ix]) + b * gx[j + 1, ix]
        if m > 2 and m % 2:
            a = gy[m - 1, iy]
            for ix in range(n):
                row[ix] += a * gx[m - 1, ix]


@njit(cache=True)
def _apply_layers(out, static, keep):
    """ψ's static layers on a grid of φ + objects, in place: ``out += static``, then
    ``out *= keep`` (the free-space mask); either may be empty (0, 0), a layer the field has
    not. :meth:`RiskField.apply_layers` and the compiled env step both apply them here."""
    n = out.shape[0]
    if static.size:
        for iy in range(n):
            for ix in range(n):
                out[iy, ix] += static[iy, ix]
    if keep.size:
        for iy in range(n):
            for ix in range(n):
                out[iy, ix] *= keep[iy, ix]


@njit(cache=True, parallel=True)
def _separable_grids(axis, centers, amplitudes, inv_two_sigma2, counts, bases, out):
    for b in prange(out.shape[0]):
        e = np.int64(b)   # one index type, so numba compiles _separable_grid once
        m = counts[e]
        _separable_grid(axis, centers[e, :m], amplitudes[e, :m], inv_two_sigma2[e, :m], bases[e],
                        out[e])


_FMAX = float(np.finfo(np.float64).max)
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)
_ZERO_MASS = 1e-12   # ψ in free space below this fraction of its mass over Q counts as none
_MAX_PROPOSALS = 10_000_000   # draws sample() tries before it calls ψ empty in free space
_MAX_BATCH = 1 << 20


def _normal_cdf(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def _rings(shape) -> list[np.ndarray]:
    """The boundary rings of a shapely (Multi)Polygon, each (K, 2) without the closing vertex,
    oriented with the region on their left (exteriors counter-clockwise, holes clockwise)."""
    parts = getattr(shape, "geoms", [shape])
    out = []
    for part in parts:
        if part.is_empty:
            continue
        part = orient(part, 1.0)
        for ring in (part.exterior, *part.interiors):
            out.append(np.asarray(ring.coords, dtype=float)[:-1])
    return out


def gaussian_mass(shape, center: Sequence[float], amplitude: float, sigma: float) -> float:
    """∫ over a shapely (Multi)Polygon of ``amplitude·exp(−‖q − center‖² / (2 sigma²))`` dq.

    By Green's theorem in polar coordinates about the centre, the integral is the sum over the
    boundary edges of ``∫ F(r(θ)) dθ`` with ``F(R) = amplitude·sigma²·(1 − exp(−R²/2σ²))``;
    along an edge ``dθ = δ dτ / (δ² + τ²)`` (δ the edge line's signed distance from the centre,
    τ the position along it), so each edge is a 1-D integral of the smooth (entire)
    ``F(R)/R²``, done by 16-point Gauss–Legendre on pieces graded geometrically away from the
    foot of the perpendicular (σ/2, σ, 2σ, …): exact to rounding for any σ and edge length.
    """
    cx, cy = float(center[0]), float(center[1])
    two_s2 = 2.0 * float(sigma) ** 2
    lo_all, hi_all, factor_all, d2_all = [], [], [], []
    for ring in _rings(shape):
        a = ring - (cx, cy)
        b = np.roll(a, -1, axis=0)
        e = b - a
        length = np.hypot(e[:, 0], e[:, 1])
        ok = length > 0
        a, b, e, length = a[ok], b[ok], e[ok], length[ok]
        u = e / length[:, None]
        ta = (a * u).sum(axis=1)
        tb = ta + length
        delta = a[:, 0] * u[:, 1] - a[:, 1] * u[:, 0]
        for k in range(len(a)):
            lo, hi = ta[k], tb[k]
            reach = max(abs(lo), abs(hi))
            steps = [0.0]
            if reach > 0.5 * sigma:
                doublings = math.ceil(math.log2(2.0 * reach / sigma))
                grade = 0.5 * sigma * 2.0 ** np.arange(doublings + 1)
                steps = np.concatenate([-grade[::-1], [0.0], grade])
            cuts = np.concatenate([[lo], [s for s in steps if lo < s < hi], [hi]])
            lo_all.append(cuts[:-1])
            hi_all.append(cuts[1:])
            factor_all.append(np.full(len(cuts) - 1, delta[k]))
            d2_all.append(np.full(len(cuts) - 1, delta[k] * delta[k]))
    if not lo_all:
        return 0.0
    lo, hi = np.concatenate(lo_all), np.concatenate(hi_all)
    factor, d2 = np.concatenate(factor_all), np.concatenate(d2_all)
    half, mid = 0.5 * (hi - lo), 0.5 * (hi + lo)
    tau = mid[:, None] + half[:, None] * _GL_NODES[None, :]
    w = (d2[:, None] + tau * tau) / two_s2
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(w > 1e-300, -np.expm1(-w) / np.where(w > 1e-300, w, 1.0), 1.0)
    per_piece = half * (g @ _GL_WEIGHTS)
    return float(0.5 * amplitude * np.dot(factor, per_piece))


class RiskField:
    """ψ of one scenario on its ``resolution × resolution`` midpoint grid over ``[0, side]²``.

    ψ(q, t) = (φ + Σ_j A_j exp(−‖q − m_j(t)‖² / 2σ_j²) + S(q)) · 1_free(q), where the static
    layer S is the sum of the ``zones`` weights (ψ gains ``weight`` inside each polygon) and the
    ``raster`` pixel holding q, and 1_free is 1 in the free space ``free`` (a
    :class:`~tocc_env.geometry.FreeSpace`; ``None``: all of Q) and exactly 0 outside it.

    Args:
        side, resolution: the square Q = [0, side]² and its grid.
        base_risk: φ.
        objects: the moving :class:`RiskObject` s.
        zones: ``(weight, polygon)`` pairs (polygons as (x, y) vertex sequences).
        raster: (R, C) non-negative values over Q, row 0 at y = 0 and column 0 at x = 0: pixel
            (r, c) covers ``[c·side/C, (c+1)·side/C] × [r·side/R, (r+1)·side/R]``.
        free: the free space ψ is restricted to.

    Without zones, raster and free space every result is bit-for-bit what it was before the
    layers existed (the same grid, the same points, the same random draws).
    """

    def __init__(self, side: float, resolution: int, base_risk: float, objects: tuple[RiskObject, ...],
                 zones: Sequence = (), raster: Any = None, free: Any = None):
        self.side = float(side)
        self.resolution = int(resolution)
        self.base_risk = float(base_risk)
        self.objects = tuple(objects)
        h = self.side / self.resolution
        self.cell_area = h * h
        self.axis = (np.arange(self.resolution) + 0.5) * h
        self._amplitudes = np.array([o.amplitude for o in self.objects], dtype=float)
        with np.errstate(divide="ignore", over="ignore"):
            self._inv_two_sigma2 = 0.5 / np.square([o.sigma for o in self.objects], dtype=float)
        self.zones = tuple((float(w), tuple((float(x), float(y)) for x, y in poly))
                           for w, poly in zones)
        self.raster = None if raster is None else np.array(raster, dtype=float)
        if self.raster is not None and (self.raster.ndim != 2 or min(self.raster.shape) < 1
                                        or not (np.isfinite(self.raster)
                                                & (self.raster >= 0)).all()):
            raise ValueError("raster must be a non-empty 2-D grid of finite non-negative values")
        if any(not (math.isfinite(w) and w >= 0) for w, _ in self.zones):
            raise ValueError("zone weights must be finite and non-negative")
        self.free = free
        if free is not None and (free.resolution != self.resolution or free.side != self.side):
            raise ValueError(f"the free space's grid ({free.resolution} cells over side "
                             f"{free.side}) is not the field's ({self.resolution} over {self.side})")
        self.static = self._static_grid()
        self.mask = None if free is None else np.asarray(free.mask, dtype=bool)
        self._keep = None if free is None else self.mask.astype(float)
        self.layered = self.static is not None or self.mask is not None
        # ψ is then finite and non-negative everywhere (every term is between 0 and its
        # amplitude), which the env's compiled step relies on instead of checking the grid.
        peak = self.base_risk + sum(o.amplitude for o in self.objects)   # floats: inf, no warning
        peak += self._static_peak()
        if not 0.0 <= self.base_risk <= peak <= _FMAX / 2:
            raise ValueError(f"base_risk ({self.base_risk}) plus the objects' amplitudes and the "
                             f"static layers must be a non-negative number below "
                             f"{_FMAX / 2:.3g}, so that ψ stays finite")
        if not np.isfinite(self._inv_two_sigma2).all():
            raise ValueError("object sigma is too small: 1/(2·sigma²) overflows")
        self._static_masses: np.ndarray | None = None
        self._sampling: dict[str, Any] | None = None

    # ---- the static layer ----------------------------------------------------------------------
    def _static_peak(self) -> float:
        zones = sum(w for w, _ in self.zones)
        return zones + (float(self.raster.max()) if self.raster is not None else 0.0)

    def _pixels(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of the raster pixel holding each point (clipped to the raster)."""
        rows, cols = self.raster.shape
        r = np.clip(np.floor(y * rows / self.side), 0, rows - 1).astype(np.intp)
        c = np.clip(np.floor(x * cols / self.side), 0, cols - 1).astype(np.intp)
        return r, c

    def _static_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """S at points (arrays of the same shape): zone weights in order, then the raster."""
        out = np.zeros(np.broadcast(x, y).shape)
        for (w, poly), shape in zip(self.zones, self._zone_shapes()):
            out += w * shapely.contains_xy(shape, x, y)
        if self.raster is not None:
            r, c = self._pixels(*np.broadcast_arrays(x, y))
            out += self.raster[r, c]
        return out

    def _static_grid(self) -> np.ndarray | None:
        if not self.zones and self.raster is None:
            return None
        return self._static_at(self.axis[None, :], self.axis[:, None])

    def _zone_shapes(self) -> list:
        if not hasattr(self, "_zone_geoms"):
            self._zone_geoms = [Polygon(poly) for _, poly in self.zones]
            for g in self._zone_geoms:
                shapely.prepare(g)
        return self._zone_geoms

    def _region(self):
        """Where ψ can be non-zero: the free space, or Q."""
        if self.free is not None:
            return self.free.shape
        return box(0.0, 0.0, self.side, self.side)

    def _free_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether points lie in the interior of free space (the grid mask's test)."""
        shape = self.free.shape
        shapely.prepare(shape)
        return shapely.contains_xy(shape, x, y)

    # ---- ψ ------------------------------------------------------------------------------------
    def centers(self, t: float) -> np.ndarray:
        """(M, 2) object centres m_j(t)."""
        # A plain loop into a flat list: a third cheaper than np.array of a comprehension of
        # tuples (a comprehension is a function call on Python 3.11; nested lists convert slower).
        xy = []
        for o in self.objects:
            xy += o.path.position(t, self.side)
        return np.array(xy, dtype=float).reshape(-1, 2)

    def grid(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """ψ at the grid cell centres, shape (n, n) indexed ``[iy, ix]``: exactly 0 at the
        cells whose centre lies outside free space."""
        n = self.resolution
        if out is None:
            out = np.empty((n, n))
        _separable_grid(*self.grid_arguments(t), out)
        if self.layered:
            self.apply_layers(out)
        return out

    def grid_arguments(self, t: float) -> tuple:
        """What the compiled grid kernel reads at time ``t``, for a compiled caller that fills
        the grid itself (:class:`~tocc_env.simulation.CoverageSim`): axis, centres, amplitudes,
        1/2σ², base risk. That is φ and the objects only: where :attr:`layered`, the caller
        then applies :meth:`apply_layers` (or calls :meth:`grid`)."""
        return self.axis, self.centers(t), self._amplitudes, self._inv_two_sigma2, self.base_risk

    def layer_arguments(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`apply_layers`'s two layers for a compiled caller that applies them itself:
        the static layer to add and the free-space mask (1.0 / 0.0) to multiply by, each
        (n, n), or (0, 0) where the field has none."""
        none = np.empty((0, 0))
        return (none if self.static is None else self.static,
                none if self._keep is None else self._keep)

    def apply_layers(self, out: np.ndarray) -> np.ndarray:
        """Turn the grid of φ + objects in ``out`` (n, n) into ψ in place: add the static
        layer, then zero the cells outside free space. A no-op without layers."""
        if self.layered:
            _apply_layers(out, *self.layer_arguments())
        return out

    def at(self, points: np.ndarray, t: float) -> np.ndarray:
        """ψ at arbitrary points (K, 2): 0 outside free space (its boundary included, as on
        the grid), zones by point-in-polygon, the raster by the pixel holding the point."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(pts), self.base_risk)
        for (cx, cy), amp, k in zip(self.centers(t), self._amplitudes, self._inv_two_sigma2):
            out += amp * np.exp(-k * ((pts[:, 0] - cx) ** 2 + (pts[:, 1] - cy) ** 2))
        if self.layered:
            x, y = pts[:, 0], pts[:, 1]
            if self.static is not None:
                out += self._static_at(x, y)
            if self.free is not None:
                out *= self._free_xy(x, y)
        return out

    # ---- masses and sampling ------------------------------------------------------------------
    def _object_masses_in_q(self, centers: np.ndarray) -> list[float]:
        masses = []
        for (cx, cy), obj in zip(centers, self.objects):
            s = obj.sigma
            px = _normal_cdf((self.side - cx) / s) - _normal_cdf(-cx / s)
            py = _normal_cdf((self.side - cy) / s) - _normal_cdf(-cy / s)
            masses.append(obj.amplitude * 2.0 * math.pi * s * s * px * py)
        return masses

    def _static_component_masses(self) -> np.ndarray:
        """Mass in free space of each zone, then (if any) of the raster (exact areas)."""
        if self._static_masses is None:
            region = self._region()
            masses = [w * shapely.intersection(shape, region).area
                      for (w, _), shape in zip(self.zones, self._zone_shapes())]
            if self.raster is not None:
                masses.append(float((self.raster * self._pixel_areas()).sum()))
            self._static_masses = np.array(masses, dtype=float)
        return self._static_masses

    def _pixel_areas(self) -> np.ndarray:
        """(R, C) the area of each raster pixel in free space."""
        rows, cols = self.raster.shape
        pw, ph = self.side / cols, self.side / rows
        areas = np.full((rows, cols), pw * ph)
        if self.free is None:
            return areas
        r, c = np.nonzero(self.raster > 0)
        boxes = shapely.box(c * pw, r * ph, (c + 1) * pw, (r + 1) * ph)
        region = self.free.shape
        shapely.prepare(region)
        inside = shapely.contains(region, boxes)
        cut = ~inside
        part = np.zeros(len(boxes))
        part[cut] = shapely.area(shapely.intersection(boxes[cut], region))
        part[inside] = pw * ph
        areas[:] = 0.0
        areas[r, c] = part
        return areas

    def component_masses(self, t: float) -> np.ndarray:
        """Exact mass in free space of the base risk, of each object, of each zone and of the
        raster (its entry only where there is one), shape (1 + M + Z [+ 1],).

        Without free space the base and the objects are over Q (erf); in free space the base is
        φ times its area and each object's mass is integrated over the free polygon's boundary
        (:func:`gaussian_mass`). Their sum is ∫_free ψ, what the grid's sum times the cell area
        approximates.
        """
        centers = self.centers(t)
        if not self.layered:
            return np.array([self.base_risk * self.side * self.side]
                            + self._object_masses_in_q(centers))
        if self.free is None:
            dynamic = [self.base_risk * self.side * self.side] + self._object_masses_in_q(centers)
        else:
            region = self.free.shape
            dynamic = [self.base_risk * region.area]
            dynamic += [max(gaussian_mass(region, c, o.amplitude, o.sigma), 0.0)
                        for c, o in zip(centers, self.objects)]
        return np.concatenate([dynamic, self._static_component_masses()])

    def sample(self, rng: np.random.Generator, t: float, count: int) -> np.ndarray:
        """``count`` points drawn exactly from ψ(·, t), shape (count, 2): in Q, and only in
        free space where there is one.

        ψ is a mixture of a uniform part and truncated Gaussians; pick a component by its mass,
        then draw from it (rejection per axis, which accepts with the component's own in-Q mass).
        With layers, the zones (uniform in each zone's part of free space, mass weight · area)
        and the raster's pixels (uniform in each, mass value · area) join the mixture, and a
        draw outside free space is thrown away and drawn again (rejection against the free
        space: exact, and the accepted draws follow ψ restricted to it).

        Raises:
            ValueError: if ψ has no mass (in free space).
        """
        if not self.layered:
            return self._sample_plain(rng, t, count)
        return self._sample_layered(rng, t, count)

    def _sample_plain(self, rng: np.random.Generator, t: float, count: int) -> np.ndarray:
        weights = self.component_masses(t)
        total = weights.sum()
        if not total > 0.0:
            raise ValueError("the risk density has zero mass: no accident can be drawn from it")
        comp = rng.choice(len(weights), size=count, p=weights / total)
        out = rng.uniform(0.0, self.side, size=(count, 2))
        self._gaussian_draws(rng, self.centers(t), comp, out)
        return out

    def _gaussian_draws(self, rng, centers, comp, out) -> None:
        """Into ``out``'s rows with ``comp == j`` (j = 1 … M): object j's Gaussian truncated to Q."""
        for j in range(1, len(self.objects) + 1):
            idx = np.flatnonzero(comp == j)
            sigma = self.objects[j - 1].sigma
            for axis in (0, 1):
                todo = idx
                while todo.size:
                    draw = rng.normal(centers[j - 1, axis], sigma, size=todo.size)
                    ok = (draw >= 0.0) & (draw <= self.side)
                    out[todo[ok], axis] = draw[ok]
                    todo = todo[~ok]

    def _sampler(self) -> dict[str, Any]:
        """The static parts of the layered sampler: zone regions and their boxes, the raster's
        pixel probabilities (built once)."""
        if self._sampling is None:
            region = self._region()
            zones = []
            for shape in self._zone_shapes():
                part = shapely.intersection(shape, region)
                shapely.prepare(part)
                zones.append((part, part.bounds if not part.is_empty else None))
            pixels = None
            if self.raster is not None:
                mass = self.raster.ravel()
                pixels = mass / mass.sum() if mass.sum() > 0 else None
            self._sampling = {"zones": zones, "pixels": pixels}
        return self._sampling

    def _propose(self, rng: np.random.Generator, centers: np.ndarray, weights: np.ndarray,
                 count: int) -> np.ndarray:
        """``count`` draws from the layered mixture (before the free-space test)."""
        m = len(self.objects)
        comp = rng.choice(len(weights), size=count, p=weights / weights.sum())
        out = rng.uniform(0.0, self.side, size=(count, 2))
        self._gaussian_draws(rng, centers, comp, out)
        plan = self._sampler()
        for z, (part, bounds) in enumerate(plan["zones"]):
            todo = np.flatnonzero(comp == 1 + m + z)
            while todo.size:   # uniform in the box, kept in the zone's part of free space
                x = rng.uniform(bounds[0], bounds[2], size=todo.size)
                y = rng.uniform(bounds[1], bounds[3], size=todo.size)
                ok = shapely.contains_xy(part, x, y)
                out[todo[ok], 0], out[todo[ok], 1] = x[ok], y[ok]
                todo = todo[~ok]
        if self.raster is not None:
            idx = np.flatnonzero(comp == len(weights) - 1)
            if idx.size:
                rows, cols = self.raster.shape
                pix = rng.choice(rows * cols, size=idx.size, p=plan["pixels"])
                u = rng.uniform(0.0, 1.0, size=(idx.size, 2))
                out[idx, 0] = (pix % cols + u[:, 0]) * (self.side / cols)
                out[idx, 1] = (pix // cols + u[:, 1]) * (self.side / rows)
        return out

    def _sample_layered(self, rng: np.random.Generator, t: float, count: int) -> np.ndarray:
        centers = self.centers(t)
        # The proposal: φ over Q, the objects truncated to Q, the zones already in free space,
        # the raster over Q (its pixels' full areas).
        weights = np.array([self.base_risk * self.side * self.side]
                           + self._object_masses_in_q(centers)
                           + [w * part.area for (w, _), (part, _) in
                              zip(self.zones, self._sampler()["zones"])]
                           + ([float(self.raster.sum()) * self.side * self.side
                               / self.raster.size] if self.raster is not None else []))
        total = weights.sum()
        if not total > 0.0:
            raise ValueError("the risk density has zero mass: no accident can be drawn from it")
        out = np.empty((count, 2))
        filled, tried, kept = 0, 0, 0
        while filled < count:
            need = count - filled
            # As many draws as should fill the rest at the acceptance seen so far; the first
            # accepted ones are kept, in order, so the draws stay independent and exact.
            batch = min(max(need, math.ceil(need * (tried + 2) / (kept + 1))), _MAX_BATCH)
            pts = self._propose(rng, centers, weights, batch)
            ok = np.ones(batch, dtype=bool) if self.free is None else self._free_xy(pts[:, 0],
                                                                                      pts[:, 1])
            good = pts[ok][:need]
            out[filled:filled + len(good)] = good
            filled += len(good)
            tried += batch
            kept += int(ok.sum())
            if kept == 0 and tried >= _MAX_PROPOSALS:
                raise ValueError(f"the risk density has no mass in free space at t = {t}: "
                                 f"no accident can be drawn from it")
        return out

def grid_batch(fields: Sequence[RiskField], times: Sequence[float], out: np.ndarray) -> np.ndarray:
    """``fields[k].grid(times[k])`` into ``out[k]`` for every k, in one compiled pass on all cores.

    The fields must share the grid (side and resolution); ``out`` is (K, n, n). Bit-identical to
    K calls of :meth:`RiskField.grid`: the same kernel on the same numbers, one field per thread
    (then each field's static layer and free-space mask, where it has them).
    """
    count = len(fields)
    most = max(len(f.objects) for f in fields)
    centers = np.zeros((count, most, 2))
    amplitudes = np.zeros((count, most))
    inv_two_sigma2 = np.zeros((count, most))
    counts = np.empty(count, dtype=np.int64)
    bases = np.empty(count)
    for k, (f, t) in enumerate(zip(fields, times)):
        m = counts[k] = len(f.objects)
        if m:
            centers[k, :m] = f.centers(float(t))
            amplitudes[k, :m] = f._amplitudes
            inv_two_sigma2[k, :m] = f._inv_two_sigma2
        bases[k] = f.base_risk
    _separable_grids(fields[0].axis, centers, amplitudes, inv_two_sigma2, counts, bases, out)
    for k, f in enumerate(fields):
        if f.layered:   # the static layer and the free-space mask, as grid() applies them
            f.apply_layers(out[k])
    return out

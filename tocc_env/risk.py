"""The time-varying risk density ψ(q, t) = φ + Σ_j A_j exp(−‖q − m_j(t)‖² / 2σ_j²).

``RiskField`` evaluates ψ on the midpoint grid (separable Gaussians: two 1-D exponentials and an
outer product per object), pointwise, and samples points from ψ exactly (for accidents).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange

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


@njit(cache=True, parallel=True)
def _separable_grids(axis, centers, amplitudes, inv_two_sigma2, counts, bases, out):
    for b in prange(out.shape[0]):
        e = np.int64(b)   # one index type, so numba compiles _separable_grid once
        m = counts[e]
        _separable_grid(axis, centers[e, :m], amplitudes[e, :m], inv_two_sigma2[e, :m], bases[e],
                        out[e])


_FMAX = float(np.finfo(np.float64).max)


def _normal_cdf(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


class RiskField:
    """ψ of one scenario on its ``resolution × resolution`` midpoint grid over ``[0, side]²``."""

    def __init__(self, side: float, resolution: int, base_risk: float, objects: tuple[RiskObject, ...]):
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
        # ψ is then finite and non-negative everywhere (every term is between 0 and its
        # amplitude), which the env's compiled step relies on instead of checking the grid.
        peak = self.base_risk + sum(o.amplitude for o in self.objects)   # floats: inf, no warning
        if not 0.0 <= self.base_risk <= peak <= _FMAX / 2:
            raise ValueError(f"base_risk ({self.base_risk}) plus the objects' amplitudes must be a "
                             f"non-negative number below {_FMAX / 2:.3g}, so that ψ stays finite")
        if not np.isfinite(self._inv_two_sigma2).all():
            raise ValueError("object sigma is too small: 1/(2·sigma²) overflows")

    def centers(self, t: float) -> np.ndarray:
        """(M, 2) object centres m_j(t)."""
        # A plain loop into a flat list: a third cheaper than np.array of a comprehension of
        # tuples (a comprehension is a function call on Python 3.11; nested lists convert slower).
        xy = []
        for o in self.objects:
            xy += o.path.position(t, self.side)
        return np.array(xy, dtype=float).reshape(-1, 2)

    def grid(self, t: float, out: np.ndarray | None = None) -> np.ndarray:
        """ψ at the grid cell centres, shape (n, n) indexed ``[iy, ix]``."""
        n = self.resolution
        if out is None:
            out = np.empty((n, n))
        _separable_grid(*self.grid_arguments(t), out)
        return out

    def grid_arguments(self, t: float) -> tuple:
        """What the compiled grid kernel reads at time ``t``, for a compiled caller that fills
        the grid itself (:class:`~tocc_env.simulation.CoverageSim`): axis, centres, amplitudes,
        1/2σ², base risk."""
        return self.axis, self.centers(t), self._amplitudes, self._inv_two_sigma2, self.base_risk

    def at(self, points: np.ndarray, t: float) -> np.ndarray:
        """ψ at arbitrary points (K, 2)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(pts), self.base_risk)
        for (cx, cy), amp, k in zip(self.centers(t), self._amplitudes, self._inv_two_sigma2):
            out += amp * np.exp(-k * ((pts[:, 0] - cx) ** 2 + (pts[:, 1] - cy) ** 2))
        return out

    def component_masses(self, t: float) -> np.ndarray:
        """Exact mass over Q of the base risk and of each object (erf), shape (1 + M,)."""
        masses = [self.base_risk * self.side * self.side]
        for (cx, cy), obj in zip(self.centers(t), self.objects):
            s = obj.sigma
            px = _normal_cdf((self.side - cx) / s) - _normal_cdf(-cx / s)
            py = _normal_cdf((self.side - cy) / s) - _normal_cdf(-cy / s)
            masses.append(obj.amplitude * 2.0 * math.pi * s * s * px * py)
        return np.array(masses)

    def sample(self, rng: np.random.Generator, t: float, count: int) -> np.ndarray:
        """``count`` points drawn exactly from ψ(·, t) restricted to Q, shape (count, 2).

        ψ is a mixture of a uniform part and truncated Gaussians; pick a component by its mass,
        then draw from it (rejection per axis, which accepts with the component's own in-Q mass).
        """
        weights = self.component_masses(t)
        total = weights.sum()
        if not total > 0.0:
            raise ValueError("the risk density has zero mass: no accident can be drawn from it")
        comp = rng.choice(len(weights), size=count, p=weights / total)
        out = rng.uniform(0.0, self.side, size=(count, 2))
        centers = self.centers(t)
        for j in range(1, len(weights)):
            idx = np.flatnonzero(comp == j)
            sigma = self.objects[j - 1].sigma
            for axis in (0, 1):
                todo = idx
                while todo.size:
                    draw = rng.normal(centers[j - 1, axis], sigma, size=todo.size)
                    ok = (draw >= 0.0) & (draw <= self.side)
                    out[todo[ok], axis] = draw[ok]
                    todo = todo[~ok]
        return out


def grid_batch(fields: Sequence[RiskField], times: Sequence[float], out: np.ndarray) -> np.ndarray:
    """``fields[k].grid(times[k])`` into ``out[k]`` for every k, in one compiled pass on all cores.

    The fields must share the grid (side and resolution); ``out`` is (K, n, n). Bit-identical to
    K calls of :meth:`RiskField.grid`: the same kernel on the same numbers, one field per thread.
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
    return out

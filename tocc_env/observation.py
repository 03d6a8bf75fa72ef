"""The per-robot local observation: what a robot sees of its own generalized Voronoi cell.

:class:`ObservationLayout` names every entry (``layout.slices``), builds the (N, D) float32 block
for the whole team in one vectorized pass, and decodes it back to SI units (``layout.unpack``), so
analytic controllers read exactly what the learned agents read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from tocc_env._validation import positive_int


@njit(cache=True)
def _fill(obs, positions, speeds, side, elapsed, centroids, prev, period, mass, cost, adjacency,
          dispatched, k):
    # One compiled pass: the layout's fixed entries (indices as in ObservationLayout.slices).
    n = positions.shape[0]
    vmax = speeds.max()
    total_mass, total_cost = mass.sum(), cost.sum()
    dist2 = np.empty(n)
    for i in range(n):
        px, py = positions[i, 0], positions[i, 1]
        obs[i, 0] = speeds[i] / vmax
        obs[i, 1] = px / side
        obs[i, 2] = py / side
        obs[i, 3] = (centroids[i, 0] - px) / side
        obs[i, 4] = (centroids[i, 1] - py) / side
        obs[i, 5] = (centroids[i, 0] - prev[i, 0]) / (period * vmax)
        obs[i, 6] = (centroids[i, 1] - prev[i, 1]) / (period * vmax)
        obs[i, 7] = mass[i] / total_mass if total_mass > 0 else 0.0
        obs[i, 8] = cost[i] / total_cost if total_cost > 0 else 0.0
        for j in range(n):
            dx, dy = positions[j, 0] - px, positions[j, 1] - py
            dist2[j] = dx * dx + dy * dy if adjacency[i, j] else np.inf
        base = 9
        for slot in range(k):
            # Selection of the next-nearest neighbour; ties go to the lower index.
            best, best_j = np.inf, -1
            for j in range(n):
                if dist2[j] < best:
                    best, best_j = dist2[j], j
            o = base + 4 * slot
            if best_j < 0:
                obs[i, o] = obs[i, o + 1] = obs[i, o + 2] = obs[i, o + 3] = 0.0
                continue
            obs[i, o] = (positions[best_j, 0] - px) / side
            obs[i, o + 1] = (positions[best_j, 1] - py) / side
            obs[i, o + 2] = speeds[best_j] / speeds[i]
            obs[i, o + 3] = 1.0
            dist2[best_j] = np.inf
        obs[i, base + 4 * k] = elapsed
        obs[i, base + 4 * k + 1] = 1.0 if dispatched[i] else 0.0


@njit(cache=True)
def _risk_maps(positions, side, density, m, out):
    """ObservationLayout.maps for B worlds: (B, N, 2) positions, (B, n, n) ψ into (B, N, M²)."""
    res = density.shape[-1]
    table = np.zeros((res + 1, res + 1))
    cum = np.empty((m + 1, m + 1))
    k = np.empty((2, m + 1), dtype=np.int64)
    f = np.empty((2, m + 1))
    area = (2.0 * res / m) ** 2
    for b in range(positions.shape[0]):
        grid = density[b]
        # Summed-area table S[iy, ix] = ∫ ψ over [0, ix·h] × [0, iy·h], in grid-cell units:
        # running sums along each row, then down each column, as numpy's cumsum adds.
        for iy in range(res):
            acc = 0.0
            for ix in range(res):
                acc += grid[iy, ix]
                table[iy + 1, ix + 1] = acc
        for iy in range(1, res):
            for ix in range(1, res + 1):
                table[iy + 1, ix] += table[iy, ix]
        top = grid.max()
        for i in range(positions.shape[1]):
            # Block edges of the egocentric window of side 2·side, in grid units, clipped to Q
            # (ψ is zero outside it).
            for a in range(2):
                centre = positions[b, i, a] / side * res
                for j in range(m + 1):
                    u = min(max(centre + (j / m * 2.0 - 1.0) * res, 0.0), float(res))
                    k[a, j] = min(int(u), res - 1)
                    f[a, j] = u - k[a, j]
            # The integral of a piecewise-constant ψ is bilinear inside each cell: exact.
            for r in range(m + 1):
                iy, fy = k[1, r], f[1, r]
                for c in range(m + 1):
                    ix, fx = k[0, c], f[0, c]
                    cum[r, c] = ((1 - fy) * ((1 - fx) * table[iy, ix] + fx * table[iy, ix + 1])
                                 + fy * ((1 - fx) * table[iy + 1, ix]
                                         + fx * table[iy + 1, ix + 1]))
            for r in range(m):
                for c in range(m):
                    block = cum[r + 1, c + 1] - cum[r, c + 1] - cum[r + 1, c] + cum[r, c]
                    block = max(block, 0.0)   # ψ ≥ 0: what is below is the differences' rounding
                    out[b, i, r * m + c] = block / area / top if top > 0 else 0.0


@njit(cache=True)
def _fill_batch(obs, positions, speeds, side, elapsed, centroids, prev, period, mass, cost,
                adjacency, dispatched, k):
    # B teams in one call: the per-call dispatch, not the arithmetic, is what a Python loop costs.
    for b in range(obs.shape[0]):
        _fill(obs[b], positions[b], speeds[b], side, elapsed[b], centroids[b], prev[b], period,
              mass[b], cost[b], adjacency[b], dispatched[b], k)


@dataclass(frozen=True)
class ObservationLayout:
    """Entries of one robot's observation vector, in order (lengths in brackets).

    =====================  ====  =============================================================
    name                   size  value (normalized)
    =====================  ====  =============================================================
    ``speed``              1     own top speed v_i / max_j v_j
    ``position``           2     own position p_i / side, in [0, 1]
    ``centroid_offset``    2     (C_i − p_i) / side, C_i the centroid of the own cell
    ``centroid_velocity``  2     (C_i(t) − C_i(t−Δ)) / Δ / max_j v_j over the last env step Δ
    ``mass_share``         1     M_i / Σ_j M_j (the risk mass the robot answers for)
    ``cost_share``         1     own cell cost / H_t
    ``neighbors``          4K    K nearest Voronoi neighbours by distance, each
                                 ((p_j − p_i) / side [2], v_j / v_i [1], mask [1]); zeros and
                                 mask 0 where there are fewer than K
    ``elapsed``            1     t / horizon
    ``dispatched``         1     1 while the robot is away at an accident (phase 2), else 0
    ``heading``            2     unicycles only (``heading=True``): (cos θ_i, sin θ_i)
    ``risk_patch``         P²    optional: ψ on a P×P egocentric window of grid cells around
                                 p_i, zero outside the own cell and outside Q, / max ψ
    ``risk_map``           M²    optional: the mean of ψ over each block of an M×M egocentric
                                 window of side 2·side centred on p_i (so all of Q is always in
                                 it, whoever's cell it is), zero outside Q, / max ψ; row-major,
                                 rows along y
    ``risk_rate``          M²    optional (``risk_rate=True``, with a risk map): how fast each
                                 block's mean ψ changes, (mean ψ(t) − mean ψ(t−Δ)) / Δ over the
                                 last env step Δ at the robot's present blocks, / max ψ(t),
                                 × side / max_j v_j (the change while the fastest robot crosses
                                 the area); 0 before the first step
    =====================  ====  =============================================================

    The risk map is what a robot needs to judge a *better basin* beyond its own cell (issue 11):
    where the risk mass lies across the whole area, coarsely. The block means are exact
    integrals of the piecewise-constant grid ψ (a bilinear read of its summed-area table), so
    they vary continuously as the robot moves. Range-limited robots have no risk map yet.

    The risk rate is where that mass is *going*: a basin worth flying to may only be worth it
    once the objects have moved, and the present map alone does not say which way they move. A
    team that reads ψ at every step has it (two looks one step apart); it is no forecast of the
    objects' paths. The planner's single relocations scored on a constant-velocity
    extrapolation of the objects from two looks 0.5 s apart do about as well as on the known
    future (held out on 8 randomized worlds × 2 starts, 0.991× greedy against 0.992×, and
    0.998× on the present density frozen).

    Range-limited robots (a scenario with ``sensing_radius`` R or ``comm_radius`` r, see
    :mod:`tocc_env.sensing`) observe only what they sense and hear: the *own cell* above is then
    the range-limited cell L_i (the points within R that robot i reaches before every robot it
    hears), ``neighbors`` are the robots it hears whose cells touch L_i, and the two shares are
    normalized by what the robot itself senses, D_i = the risk mass within R of p_i:
    ``mass_share`` = M(L_i) / D_i and ``cost_share`` = cost(L_i) / (D_i·(R/v_i)²), both in
    [0, 1] (R is the diagonal of Q where only the communication range is limited); the risk
    patch is masked to L_i and scaled by the largest ψ the robot senses. The speed
    ratio v_i / max_j v_j is the team's roster, known in advance. Nothing else enters.

    With obstacles or a non-convex area (:mod:`tocc_env.geodesic`) the cells are geodesic, and
    ``centroid_offset`` and ``centroid_velocity`` hold the *descent point* D_i = p_i −
    v_i² ∂H_t/∂p_i / (2 M_i) in C_i's place (C_i itself where the whole cell is in sight of
    p_i): eq. (10) then reads ∂H_t/∂p_i = (2/v_i²) M_i (p_i − D_i), so a controller that moves
    toward it descends H_t round the obstacles. ψ is zero outside free space, so the risk patch
    shows obstacles as zeros; the infos' ``centroid`` stays the cell's mass centroid.
    """

    n_neighbors: int = 4
    patch: int = 0
    heading: bool = False
    risk_map: int = 0
    risk_rate: bool = False
    slices: dict[str, slice] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        positive_int(self.n_neighbors, "n_neighbors", minimum=0)
        positive_int(self.patch, "risk_patch", minimum=0)
        positive_int(self.risk_map, "risk_map", minimum=0)
        if not isinstance(self.risk_rate, bool):
            raise TypeError(f"risk_rate must be True or False, got {self.risk_rate!r}")
        if self.risk_rate and not self.risk_map:
            raise ValueError("risk_rate=True is the rate of the risk map's blocks: it needs "
                             "risk_map > 0")
        sizes = [("speed", 1), ("position", 2), ("centroid_offset", 2), ("centroid_velocity", 2),
                 ("mass_share", 1), ("cost_share", 1), ("neighbors", 4 * self.n_neighbors),
                 ("elapsed", 1), ("dispatched", 1), ("heading", 2 if self.heading else 0),
                 ("risk_patch", self.patch * self.patch), ("risk_map", self.risk_map ** 2),
                 ("risk_rate", self.risk_map ** 2 if self.risk_rate else 0)]
        slices, start = {}, 0
        for name, size in sizes:
            slices[name] = slice(start, start + size)
            start += size
        object.__setattr__(self, "slices", slices)

    @property
    def size(self) -> int:
        return self.slices["risk_rate"].stop

    def describe(self) -> str:
        """The options that set the layout's entries, as its constructor takes them (for the
        messages that refuse observations of another layout)."""
        return (f"n_neighbors={self.n_neighbors}, patch={self.patch}, heading={self.heading}, "
                f"risk_map={self.risk_map}, risk_rate={self.risk_rate}")

    def build(self, *, positions: np.ndarray, speeds: np.ndarray, side: float, horizon: float,
              time: float, centroids: np.ndarray, prev_centroids: np.ndarray, period: float,
              mass: np.ndarray, cost: np.ndarray, adjacency: np.ndarray, dispatched: np.ndarray,
              density: np.ndarray | None = None, labels: np.ndarray | None = None,
              out: np.ndarray | None = None, headings: np.ndarray | None = None,
              limited: tuple | None = None, previous_density: np.ndarray | None = None
              ) -> np.ndarray:
        """The (N, size) float32 observations of the whole team.

        ``headings`` (N,) rad fill the ``heading`` entry; ``previous_density`` (ψ one ``period``
        earlier, or ``density`` itself before the first step) the ``risk_rate`` entry.
        ``limited`` = (``LimitedCells``, sensing radius, communication radius (``None``:
        unlimited), the (N,) active robots) switches to range-limited observations: the cell
        arrays given are then the limited cells', and the shares and the risk patch are
        normalized and masked as the class docstring says.
        """
        n = len(positions)
        obs = np.empty((n, self.size), dtype=np.float32) if out is None else out
        _fill(obs, positions, speeds, side, time / horizon, centroids, prev_centroids, period,
              mass, cost, adjacency, dispatched, self.n_neighbors)
        own = top = None
        if limited is not None:
            if self.risk_map:
                raise ValueError("risk_map is not available to range-limited robots yet: use "
                                 "risk_map=0 with sensing_radius or comm_radius")
            own = self._limit(obs, limited, positions, speeds, side, density)
            if self.patch:
                top = self._sensed_peaks(positions, side, density, limited[1])
        if self.patch:
            obs[:, self.slices["risk_patch"]] = self.patches(positions, side, density, labels,
                                                             own=own, top=top)
        self.fill_risk(obs, positions, speeds, side, density, previous_density, period)
        if self.heading:
            if headings is None:
                raise ValueError("a layout with heading=True needs headings= (N,), rad")
            obs[:, self.slices["heading"]] = self.headings(headings)
        return obs

    @staticmethod
    def headings(headings: np.ndarray) -> np.ndarray:
        """The ``heading`` entries (…, 2), (cos θ, sin θ), of headings θ (…,) rad."""
        return np.stack([np.cos(headings), np.sin(headings)], axis=-1)

    def _limit(self, obs: np.ndarray, limited: tuple, positions: np.ndarray,
               speeds: np.ndarray, side: float, density: np.ndarray | None
               ) -> np.ndarray | None:
        """Range-limited shares written into ``obs``; the own-cell masks for the risk patch."""
        from tocc_env.sensing import limited_mask
        cells, radius, comm, active = limited
        reach = math.sqrt(2.0) * side if radius is None else min(radius, math.sqrt(2.0) * side)
        sensed = cells.disk_mass
        with np.errstate(divide="ignore", invalid="ignore"):
            mass_share = np.where(sensed > 0, cells.mass / sensed, 0.0)
            cost_share = np.where(sensed > 0, cells.cost / (sensed * (reach / speeds) ** 2), 0.0)
        obs[:, self.slices["mass_share"].start] = mass_share
        obs[:, self.slices["cost_share"].start] = cost_share
        if not self.patch:
            return None
        return np.stack([limited_mask(positions, speeds, density.shape, side, radius, comm, i,
                                      active) for i in range(len(positions))])

    @staticmethod
    def _sensed_peaks(positions: np.ndarray, side: float, density: np.ndarray,
                      radius: float | None) -> np.ndarray:
        """(N,) the largest ψ each robot senses (grid cells within ``radius`` of it)."""
        n = density.shape[-1]
        h = side / n
        centres = (np.arange(n) + 0.5) * h
        peaks = np.zeros(len(positions))
        for i, (x, y) in enumerate(positions):
            r = math.inf if radius is None else radius
            cols = np.flatnonzero(np.abs(centres - x) <= r)
            rows = np.flatnonzero(np.abs(centres - y) <= r)
            if cols.size and rows.size:
                d2 = (centres[cols][None, :] - x) ** 2 + (centres[rows][:, None] - y) ** 2
                inside = d2 <= r * r
                if inside.any():
                    peaks[i] = density[np.ix_(rows, cols)][inside].max()
        return peaks

    def build_batch(self, *, positions: np.ndarray, speeds: np.ndarray, side: float,
                    horizon: float, time: np.ndarray, centroids: np.ndarray,
                    prev_centroids: np.ndarray, period: float, mass: np.ndarray, cost: np.ndarray,
                    adjacency: np.ndarray, dispatched: np.ndarray,
                    patches: np.ndarray | None = None, out: np.ndarray | None = None
                    ) -> np.ndarray:
        """:meth:`build` for B teams at once (every array gains a leading B axis, ``time`` is
        (B,)): the (B, N, size) block, bit-identical to B calls of :meth:`build`.

        With the risk patch, ``patches`` (B, N, P²) are the teams' :meth:`patches`, cut out
        where each team's ψ and labels were at hand.
        """
        if self.risk_map:
            raise ValueError("build_batch() has no risk_map yet: use build() per team (the "
                             "ParallelEnv), or risk_map=0")
        if self.patch and patches is None:
            raise ValueError("build_batch() with risk_patch > 0 needs patches= (B, N, P²), from "
                             "ObservationLayout.patches() on each team's density and labels")
        b, n = speeds.shape
        obs = np.empty((b, n, self.size), dtype=np.float32) if out is None else out
        _fill_batch(obs, positions, speeds, side, time / horizon, centroids, prev_centroids,
                    period, mass, cost, adjacency, dispatched, self.n_neighbors)
        if self.patch:
            obs[..., self.slices["risk_patch"]] = patches
        return obs

    def patches(self, positions: np.ndarray, side: float, density: np.ndarray,
                labels: np.ndarray, own: np.ndarray | None = None,
                top: np.ndarray | None = None) -> np.ndarray:
        """The ``risk_patch`` entries: (…, N, P²) float32 from positions (…, N, 2), ψ and cell
        labels (…, n, n); a leading world axis B is allowed on all three. ``own`` (N, n, n)
        bool, one team only, gives each robot's own cell instead of ``labels == i``, and ``top``
        (N,) its own scale instead of max ψ (range-limited robots: the limited cells, and the
        largest ψ each senses)."""
        res = density.shape[-1]
        p = self.patch
        lead, n = positions.shape[:-2], positions.shape[-2]
        offsets = np.arange(p) - (p - 1) / 2.0
        cells = np.floor(positions / side * res).astype(int).clip(0, res - 1)   # (…, N, 2) (ix, iy)
        ix = np.rint(cells[..., 0, None] + offsets).astype(int)                # (…, N, P)
        iy = np.rint(cells[..., 1, None] + offsets).astype(int)
        inside = (((ix >= 0) & (ix < res))[..., None, :]
                  & ((iy >= 0) & (iy < res))[..., :, None])                    # (…, N, P, P)
        flat = (iy.clip(0, res - 1)[..., :, None] * res
                + ix.clip(0, res - 1)[..., None, :]).reshape(lead + (n * p * p,))
        def window(grid: np.ndarray) -> np.ndarray:   # [row = y, column = x] around each robot
            return np.take_along_axis(grid.reshape(lead + (res * res,)), flat, axis=-1
                                      ).reshape(lead + (n, p, p))
        if own is None:
            own = window(labels) == np.arange(n)[:, None, None]
        else:
            own = np.take_along_axis(own.reshape(n, res * res), flat.reshape(n, p * p),
                                     axis=-1).reshape(n, p, p)
        top = (density.max(axis=(-2, -1))[..., None, None, None] if top is None
               else top[:, None, None])
        values = np.divide(window(density), top, out=np.zeros(lead + (n, p, p)), where=top > 0)
        return np.where(inside & own, values, 0.0).reshape(lead + (n, p * p)).astype(np.float32)

    def maps(self, positions: np.ndarray, side: float, density: np.ndarray) -> np.ndarray:
        """The ``risk_map`` entries: (…, N, M²) float32 from positions (…, N, 2) and ψ (…, n, n);
        a leading world axis is allowed on both."""
        pos = np.asarray(positions, dtype=float)
        return self._maps(pos, side, np.asarray(density, dtype=float), np.float32)

    def _maps(self, pos: np.ndarray, side: float, dens: np.ndarray, dtype: type) -> np.ndarray:
        lead, n, res = pos.shape[:-2], pos.shape[-2], dens.shape[-1]
        out = np.empty(lead + (n, self.risk_map ** 2), dtype=dtype)
        _risk_maps(np.ascontiguousarray(pos.reshape(-1, n, 2)), float(side),
                   np.ascontiguousarray(dens.reshape(-1, res, res)), self.risk_map,
                   out.reshape(-1, n, self.risk_map ** 2))
        return out

    def fill_risk(self, obs: np.ndarray, positions: np.ndarray, speeds: np.ndarray,
                  side: float, density: np.ndarray | None,
                  previous_density: np.ndarray | None, period: float) -> None:
        """Write the ``risk_map`` and ``risk_rate`` entries of the layout (none, one or both)
        into ``obs`` (…, N, size), bit for bit as :meth:`maps` and :meth:`rates` give them
        (the rate's top speed is max ``speeds``)."""
        if not self.risk_map:
            return
        if density is None:
            raise ValueError("a layout with risk_map > 0 needs density= (ψ on the grid, n × n)")
        pos = np.asarray(positions, dtype=float)
        now = np.asarray(density, dtype=float)
        # One float64 map of ψ now serves both entries: the kernel rounds to float32 only on
        # storing, as this assignment does.
        present = self._maps(pos, side, now, np.float64)
        obs[..., self.slices["risk_map"]] = present
        if self.risk_rate:
            if previous_density is None:
                raise ValueError("a layout with risk_rate=True needs previous_density= (ψ one "
                                 "period earlier, or density itself before the first step)")
            obs[..., self.slices["risk_rate"]] = self._rates(pos, side, now, present,
                                                             previous_density, period,
                                                             float(np.max(speeds)))

    def rates(self, positions: np.ndarray, side: float, density: np.ndarray,
              previous: np.ndarray, period: float, top_speed: float) -> np.ndarray:
        """The ``risk_rate`` entries: (…, N, M²) float32 from positions (…, N, 2), ψ now and
        ``period`` s earlier (…, n, n), and the team's top speed max_j v_j; both maps are read
        at the present positions, so the entry is the field's change, not the robot's motion."""
        pos = np.asarray(positions, dtype=float)
        now = np.asarray(density, dtype=float)
        return self._rates(pos, side, now, self._maps(pos, side, now, np.float64), previous,
                           period, top_speed)

    def _rates(self, pos: np.ndarray, side: float, now: np.ndarray, present: np.ndarray,
               previous: np.ndarray, period: float, top_speed: float) -> np.ndarray:
        before = np.asarray(previous, dtype=float)
        if now.shape != before.shape:
            raise ValueError(f"previous density has shape {before.shape}, density {now.shape}")
        if not (period > 0 and top_speed > 0):
            raise ValueError(f"period and top_speed must be > 0, got {period!r}, {top_speed!r}")
        # In float64: one step's change is ~1e-3 of a block, where float32 keeps 4 digits.
        top_now = now.max(axis=(-2, -1))[..., None, None]
        top_before = before.max(axis=(-2, -1))[..., None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            change = present - self._maps(pos, side, before, np.float64) * (top_before / top_now)
            rate = np.where(top_now > 0, change * (side / top_speed / period), 0.0)
        return rate.astype(np.float32)

    def map_centres(self, side: float) -> np.ndarray:
        """(M², 2) offsets from p_i of the centres of the ``risk_map`` blocks, in the entry's
        order (row-major, rows along y): the places a robot can point at by its map's index."""
        if not self.risk_map:
            raise ValueError("map_centres needs a layout with risk_map > 0")
        m = self.risk_map
        along = ((np.arange(m) + 0.5) / m * 2.0 - 1.0) * side
        x, y = np.meshgrid(along, along, indexing="xy")
        return np.stack([x.ravel(), y.ravel()], axis=1)

    def unpack(self, obs: np.ndarray, *, side: float, speeds: np.ndarray, horizon: float
               ) -> dict[str, np.ndarray]:
        """Decode observations (N, size) — or one robot's (size,) — back to SI units.

        Returns ``speed`` (m/s), ``position`` (m), ``centroid`` (m), ``centroid_offset`` (m),
        ``centroid_velocity`` (m/s), ``mass_share``, ``cost_share``, ``neighbor_offset`` (m,
        (…, K, 2)), ``neighbor_speed_ratio``, ``neighbor_mask``, ``elapsed`` (s), ``dispatched``.
        """
        o = np.asarray(obs, dtype=float)
        s = self.slices
        vmax = float(np.max(speeds))
        nb = o[..., s["neighbors"]].reshape(o.shape[:-1] + (self.n_neighbors, 4))
        position = o[..., s["position"]] * side
        offset = o[..., s["centroid_offset"]] * side
        return {
            "speed": o[..., s["speed"]][..., 0] * vmax,
            "position": position,
            "centroid": position + offset,
            "centroid_offset": offset,
            "centroid_velocity": o[..., s["centroid_velocity"]] * vmax,
            "mass_share": o[..., s["mass_share"]][..., 0],
            "cost_share": o[..., s["cost_share"]][..., 0],
            "neighbor_offset": nb[..., 0:2] * side,
            "neighbor_speed_ratio": nb[..., 2],
            "neighbor_mask": nb[..., 3],
            "elapsed": o[..., s["elapsed"]][..., 0] * horizon,
            "dispatched": o[..., s["dispatched"]][..., 0],
            **({"heading": np.arctan2(o[..., s["heading"]][..., 1], o[..., s["heading"]][..., 0])}
               if self.heading else {}),
        }

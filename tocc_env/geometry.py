"""The free space of a world with obstacles: the area minus its obstacles, exactly and on the grid.

A robot's arrival time at a point q is the length of its shortest path in free space over its
speed. In a polygonal free space a shortest path is straight where q is in sight, and otherwise a
chain of straight legs that bends only at *reflex* vertices of the free space (obstacle corners
that stick into it, and the inward corners of a non-convex area). So with

* ``vertices``: those reflex vertices, nudged a hair (1e-7 of the side) into free space, so that
  a sight line that grazes a corner is never mistaken for one that cuts it;
* ``vertex_distance``: the all-pairs shortest paths between them over the visibility graph
  (scipy's Dijkstra);
* ``table``: for every grid cell centre q and vertex v, the free-space distance from v to q
  (``min_u vertex_distance[v, u] + ‖u − q‖`` over the vertices u in sight of q), static; the
  geodesic kernel reads it laid out tile by tile (:meth:`FreeSpace.tiles`);

the distance from any point p to a cell centre q is ``‖p − q‖`` where q is in sight of p and
``min_v ‖p − v‖ + table[q, v]`` over the vertices v in sight of p otherwise: exact, and the
first vertex on the path (the ``v`` of the minimum, or q itself) is what the gradient of H_t
needs (:mod:`tocc_env.geodesic`).

:class:`FreeSpace` is built once per (side, area, obstacles, resolution) and shared by every
scenario with those (``free_space``). shapely checks the polygons; the sight tests, tables and
the motion's sliding along walls (:meth:`FreeSpace.slide`) are compiled loops.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import shapely
from numba import njit, prange
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient
from shapely.ops import unary_union
from shapely.validation import explain_validity

from tocc_env._validation import point

__all__ = ["FreeSpace", "free_space", "polygon", "square"]

_NUDGE = 1e-7   # how far reflex vertices move into free space, as a fraction of the side
_BACKOFF = 1e-9  # how far short of a wall a blocked move stops, as a fraction of the side
_SLIDES = 4      # walls a move may slide along within one step (a corner takes two)
_SURE = 1e-11    # farther than this from every slanted wall (a fraction of the side), a point's
                 # side of the boundary is beyond doubt (rounding is ~1e-16 of the side)

Vertices = tuple[tuple[float, float], ...]


def square(side: float) -> Vertices:
    """The vertices of Q = [0, side]², counter-clockwise from the origin (the default area)."""
    return ((0.0, 0.0), (side, 0.0), (side, side), (0.0, side))


def polygon(vertices: object, name: str) -> Vertices:
    """``vertices`` as a tuple of (x, y) floats forming a simple polygon, or an error naming
    ``name`` and what is wrong (too few vertices, a self-intersection, no area)."""
    if isinstance(vertices, (str, bytes)) or not hasattr(vertices, "__iter__"):
        raise TypeError(f"{name} must be a sequence of (x, y) vertices, got {vertices!r}")
    pts = tuple(point(p, f"{name}[{k}]") for k, p in enumerate(vertices))
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]   # a closed ring (GeoJSON's form) lists its first vertex again at the end
    if len(pts) < 3:
        raise ValueError(f"{name} must have at least 3 vertices, got {len(pts)}")
    shape = Polygon(pts)
    if not shape.is_valid:
        raise ValueError(f"{name} is not a simple polygon ({explain_validity(shape)}): its edges "
                         f"must not cross or touch each other")
    if shape.area <= 0:
        raise ValueError(f"{name} encloses no area: its vertices are collinear")
    return pts


@njit(cache=True, inline="always")
def _cross(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True)
def _blocked(ax, ay, bx, by, edges):
    """Whether the segment a→b properly crosses a boundary edge (touching does not count)."""
    for e in range(edges.shape[0]):
        cx, cy, dx, dy = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
        o1 = _cross(ax, ay, bx, by, cx, cy)
        o2 = _cross(ax, ay, bx, by, dx, dy)
        if (o1 > 0.0 and o2 > 0.0) or (o1 < 0.0 and o2 < 0.0) or o1 == o2:
            continue
        o3 = _cross(cx, cy, dx, dy, ax, ay)
        o4 = _cross(cx, cy, dx, dy, bx, by)
        if (o3 > 0.0 and o4 < 0.0) or (o3 < 0.0 and o4 > 0.0):
            return True
    return False


@njit(cache=True)
def _sight(points, targets, edges, out):
    """out[a, b]: whether targets[b] is in sight of points[a]."""
    for a in range(points.shape[0]):
        for b in range(targets.shape[0]):
            out[a, b] = not _blocked(points[a, 0], points[a, 1], targets[b, 0], targets[b, 1],
                                     edges)


@njit(cache=True, parallel=True)
def _cell_table(qx, qy, free, verts, vdist, edges, out):
    """out[v, g]: the free-space distance from vertex v to cell centre g (inf where the cell is
    not free or no path exists); a path to q leaves its last vertex u straight for q."""
    n = qx.size
    V = verts.shape[0]
    for iy in prange(n):
        seen = np.empty(V)
        for ix in range(n):
            g = iy * n + ix
            for v in range(V):
                out[v, g] = np.inf
            if not free[iy, ix]:
                continue
            x, y = qx[ix], qy[iy]
            for u in range(V):
                if _blocked(x, y, verts[u, 0], verts[u, 1], edges):
                    seen[u] = np.inf
                else:
                    seen[u] = math.hypot(x - verts[u, 0], y - verts[u, 1])
            for v in range(V):
                best = np.inf
                for u in range(V):
                    d = vdist[v, u] + seen[u]
                    best = min(best, d)
                out[v, g] = best


@njit(cache=True)
def _slide(start, end, edges, backoff, tol, out, state):
    """Each robot's move start→end, stopped just short of the first wall it would cross and
    continued along that wall (the displacement left projected onto it), up to _SLIDES walls;
    a robot whose end is out of free space stays at its start. Returns how many ends lie
    within ``tol`` of a wall (``state`` −1, see :func:`_free_or_near`): only a robust
    predicate can tell on which side those are."""
    for r in range(start.shape[0]):
        px, py = start[r, 0], start[r, 1]
        mx, my = end[r, 0] - px, end[r, 1] - py
        for _ in range(_SLIDES + 1):
            length = math.hypot(mx, my)
            if length == 0.0:
                break
            hit, wall = 2.0, -1
            for e in range(edges.shape[0]):
                cx, cy, ex, ey = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
                sx, sy = ex - cx, ey - cy
                den = mx * sy - my * sx
                if den == 0.0:
                    continue
                t = ((cx - px) * sy - (cy - py) * sx) / den   # along the move
                s = ((cx - px) * my - (cy - py) * mx) / den   # along the edge
                if 0.0 <= t <= 1.0 and 0.0 <= s <= 1.0 and t < hit:
                    hit, wall = t, e
            if wall < 0:
                px += mx
                py += my
                break
            keep = max(hit - backoff / length, 0.0)
            px += keep * mx
            py += keep * my
            sx = edges[wall, 2] - edges[wall, 0]
            sy = edges[wall, 3] - edges[wall, 1]
            rest = (1.0 - keep)
            along = (mx * sx + my * sy) * rest / (sx * sx + sy * sy)
            mx, my = along * sx, along * sy
        out[r, 0] = px
        out[r, 1] = py
    _free_or_near(out, edges, tol, state)
    near = 0
    for r in range(start.shape[0]):
        near += state[r] < 0
        if state[r] == 0:
            out[r, 0], out[r, 1] = start[r, 0], start[r, 1]
    return near


@njit(cache=True)
def _free_or_near(points, edges, tol, state):
    """``state[r]``: 1 where point r lies in free space (its boundary included), 0 where it does
    not, −1 where it lies within ``tol`` of a slanted boundary edge: there only a robust
    predicate can tell. Elsewhere the crossing count of a ray (every ring's edges, so holes
    count) is decided far above rounding, so it agrees with :meth:`FreeSpace.contains`.
    Axis-aligned edges (Q's sides, racks) are decided exactly at any distance: a robot pushed
    against Q's side stands on it."""
    for r in range(points.shape[0]):
        px, py = points[r, 0], points[r, 1]
        inside, near, on = False, False, False
        for e in range(edges.shape[0]):
            ax, ay, bx, by = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            if ay == by:   # horizontal: never crosses the ray
                on |= py == ay and min(ax, bx) <= px <= max(ax, bx)
                continue
            if ax == bx:
                on |= px == ax and min(ay, by) <= py <= max(ay, by)
            else:
                dx, dy = bx - ax, by - ay
                u = min(max(((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
                qx, qy = ax + u * dx - px, ay + u * dy - py
                near |= qx * qx + qy * qy <= tol * tol
            if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
                inside = not inside
        state[r] = 1 if on else (-1 if near else (1 if inside else 0))


class FreeSpace:
    """The free space of one world: the area minus its obstacles (see the module docstring).

    Attributes:
        side, resolution: the square Q = [0, side]² that holds the area, and its grid.
        shape: the free space as a shapely (Multi)Polygon.
        edges: (E, 4) float64 boundary edges (x0, y0, x1, y1), every ring of every part.
        vertices: (V, 2) the reflex vertices, nudged into free space.
        vertex_distance: (V, V) shortest-path lengths between them (inf between pieces).
        mask: (n, n) bool, ``mask[iy, ix]``: whether the cell centre is in free space.
        table: (n², V) the distance from each vertex to each cell centre (row ``iy·n + ix``),
            inf at cells outside free space (built on first use; the geodesic kernel reads
            these distances laid out by :meth:`tiles`).
        corners: (V, 6) each vertex's corner before the nudge and the boundary's vertices
            before and after it (which way the walls at the corner run).
        casts: (E,) bool, whether anything in free space lies behind each edge (an edge
            without, such as a wall of a convex area, hides nothing).
        pieces: the number of connected pieces of free space.
    """

    def __init__(self, side: float, area: Vertices, obstacles: tuple[Vertices, ...],
                 resolution: int):
        self.side = float(side)
        self.resolution = int(resolution)
        shape = Polygon(area)
        if obstacles:
            shape = shape.difference(unary_union([Polygon(o) for o in obstacles]))
        parts = list(shape.geoms) if isinstance(shape, MultiPolygon) else [shape]
        parts = [orient(p, 1.0) for p in parts if not p.is_empty and p.area > 0]
        self.pieces = len(parts)
        self.shape = MultiPolygon(parts) if len(parts) > 1 else (parts[0] if parts else shape)
        edges, reflex, sides = [], [], []
        for part in parts:
            for ring in (part.exterior, *part.interiors):
                xy = np.asarray(ring.coords)[:-1]
                nxt = np.roll(xy, -1, axis=0)
                edges.append(np.hstack([xy, nxt]))
                moved, around = _reflex(xy, _NUDGE * self.side)
                reflex.append(moved)
                sides.append(around)
        self.edges = np.ascontiguousarray(np.vstack(edges)) if edges else np.empty((0, 4))
        self.vertices = np.ascontiguousarray(np.vstack(reflex)) if reflex else np.empty((0, 2))
        self.corners = np.ascontiguousarray(np.vstack(sides)) if sides else np.empty((0, 6))
        V = len(self.vertices)
        seen = np.empty((V, V), dtype=np.bool_)
        _sight(self.vertices, self.vertices, self.edges, seen)
        gap = np.hypot(*(self.vertices[:, None, :] - self.vertices[None, :, :]).transpose(2, 0, 1))
        weights = np.where(seen & (gap > 0), gap, 0.0)
        if V:
            self.vertex_distance, self._before = shortest_path(
                csr_matrix(weights), method="D", directed=False, return_predecessors=True)
        else:
            self.vertex_distance, self._before = np.empty((0, 0)), np.empty((0, 0), dtype=int)
        h = self.side / self.resolution
        c = (np.arange(self.resolution) + 0.5) * h
        self.centres = c
        self.mask = shapely.contains_xy(self.shape, c[None, :], c[:, None])
        self._table: np.ndarray | None = None
        self._tiles: dict[int, tuple[np.ndarray, ...]] = {}
        self.casts = _casts(self.edges, np.vstack([self.vertices, _free_centres(self.mask, c)]),
                            self.side)

    def _corner_cells(self) -> np.ndarray:
        """(V, n²) the distance from each vertex to each cell centre (inf outside free space)."""
        n = self.resolution
        out = np.empty((len(self.vertices), n * n))
        _cell_table(self.centres, self.centres, self.mask, self.vertices,
                    np.ascontiguousarray(self.vertex_distance), self.edges, out)
        return out

    @property
    def table(self) -> np.ndarray:
        if self._table is None:
            self._table = self._corner_cells().T
        return self._table

    def tiles(self, tile: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The distances to the cells laid out for the geodesic kernel, tile by tile, built once
        per ``tile``: tiles of ``tile``×``tile`` cells (tile ``t = tr·T + tc``, T = ⌈n / tile⌉
        per side, row first), each cell at ``c = row·tile + column`` within its tile, cells
        past the grid's edge padding (inf, not free).

        Returns ``(box, tmin, table, cells)``: ``box`` (T², 4) x_min, x_max, y_min, y_max of
        each tile's free cell centres (x_min > x_max where it has none); ``tmin`` (T², V) the
        least distance from each vertex to its free cells; ``table`` (V, T², tile²) the distance
        from each vertex to each cell (:attr:`table`, rearranged: a tile's cells are
        contiguous); ``cells`` (T², 3, tile²) each cell's centre x, y (the padding repeats the
        last row and column) and inf where it is free, 0 where not (the kernel's start).
        """
        if tile not in self._tiles:
            n, V = self.resolution, len(self.vertices)
            nt = -(-n // tile)
            pad = nt * tile
            grid = np.full((V, pad, pad), np.inf)
            dist = self._table.T if self._table is not None else self._corner_cells()
            grid[:, :n, :n] = dist.reshape(V, n, n)
            table = np.ascontiguousarray(
                grid.reshape(V, nt, tile, nt, tile).transpose(0, 1, 3, 2, 4)
                .reshape(V, nt * nt, tile * tile))
            del grid
            tmin = np.ascontiguousarray(table.min(axis=2).T) if V else np.empty((nt * nt, 0))
            free = np.zeros((pad, pad), dtype=bool)
            free[:n, :n] = self.mask
            free = free.reshape(nt, tile, nt, tile).transpose(0, 2, 1, 3)
            c = self.centres[np.minimum(np.arange(pad), n - 1)]
            cx = np.broadcast_to(c.reshape(1, nt, 1, tile), free.shape).reshape(nt * nt, -1)
            cy = np.broadcast_to(c.reshape(nt, 1, tile, 1), free.shape).reshape(nt * nt, -1)
            cells = np.ascontiguousarray(np.stack(
                [cx, cy, np.where(free.reshape(nt * nt, -1), np.inf, 0.0)], axis=1))
            x = np.where(free.reshape(nt * nt, -1), cx, np.nan)
            y = np.where(free.reshape(nt * nt, -1), cy, np.nan)
            box = np.full((nt * nt, 4), [np.inf, -np.inf, np.inf, -np.inf])
            some = free.reshape(nt * nt, -1).any(axis=1)
            box[some] = np.stack([np.nanmin(x[some], axis=1), np.nanmax(x[some], axis=1),
                                  np.nanmin(y[some], axis=1), np.nanmax(y[some], axis=1)], axis=1)
            self._tiles[tile] = np.ascontiguousarray(box), tmin, table, cells
        return self._tiles[tile]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(…,) bool: whether each (…, 2) point lies in free space (the boundary counts)."""
        p = np.asarray(points, dtype=float)
        return shapely.intersects_xy(self.shape, p[..., 0], p[..., 1])

    def in_sight(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether the straight segment a→b stays in free space."""
        return not _blocked(float(a[0]), float(a[1]), float(b[0]), float(b[1]), self.edges)

    def _legs(self, a: np.ndarray) -> np.ndarray:
        """(V,) ‖a − v‖ for the vertices in sight of ``a``, inf for the others."""
        seen = np.empty((1, len(self.vertices)), dtype=np.bool_)
        _sight(np.asarray(a, dtype=float).reshape(1, 2), self.vertices, self.edges, seen)
        return np.where(seen[0], np.hypot(*(self.vertices - a).T), np.inf)

    def distance(self, a: np.ndarray, b: np.ndarray) -> float:
        """The free-space shortest-path length from a to b, m (inf between pieces)."""
        return float(np.hypot(*np.subtract(b, a))) if self.in_sight(a, b) else \
            float(self._route(np.asarray(a, float), np.asarray(b, float))[0])

    def _route(self, a: np.ndarray, b: np.ndarray) -> tuple[float, int, int]:
        """(length, first vertex, last vertex) of the shortest path a→b through vertices."""
        if not len(self.vertices):
            return math.inf, -1, -1
        total = self._legs(a)[:, None] + self.vertex_distance + self._legs(b)[None, :]
        u, w = np.unravel_index(int(np.argmin(total)), total.shape)
        return float(total[u, w]), int(u), int(w)

    def shortest_path(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(K, 2) the corners of the shortest free-space path from a to b, both ends included.

        Raises:
            ValueError: where no path joins them (they lie in different pieces of free space).
        """
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if self.in_sight(a, b):
            return np.array([a, b])
        length, u, w = self._route(a, b)
        if not np.isfinite(length):
            raise ValueError(f"no free path joins {a.tolist()} and {b.tolist()}: they lie in "
                             f"different pieces of the free space")
        chain = [w]
        while chain[-1] != u:
            chain.append(int(self._before[u, chain[-1]]))
        return np.vstack([a, self.vertices[chain[::-1]], b])

    def slide(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """(N, 2) where the moves start→end end when walls stop them: a robot stops just short
        of the first boundary edge its move would cross and goes on along it (the displacement
        left, projected onto the edge), so it never ends inside an obstacle or outside the area."""
        start = np.ascontiguousarray(start, dtype=float)
        out = np.empty_like(start)
        state = np.empty(len(out), dtype=np.int8)
        # A move that grazes a wall can stop within rounding of it, on either side: such a
        # robot stays where it was, which was free. Only ends that near a wall need shapely's
        # robust predicate (a call costs more than the whole slide).
        if _slide(start, np.ascontiguousarray(end, dtype=float), self.edges,
                  _BACKOFF * self.side, _SURE * self.side, out, state):
            near = np.flatnonzero(state < 0)
            stuck = near[~self.contains(out[near])]
            out[stuck] = start[stuck]
        return out


def _free_centres(mask: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(K, 2) the free cell centres."""
    iy, ix = np.nonzero(mask)
    return np.stack([centres[ix], centres[iy]], axis=1)


def _casts(edges: np.ndarray, targets: np.ndarray, side: float) -> np.ndarray:
    """(E,) bool: whether some target lies beyond edge e's line (on its right, away from free
    space), up to rounding; an edge that has none behind it hides nothing (the walls of a
    convex area)."""
    out = np.zeros(len(edges), dtype=bool)
    for e, (cx, cy, dx, dy) in enumerate(edges):
        beyond = (dy - cy) * (targets[:, 0] - cx) - (dx - cx) * (targets[:, 1] - cy)
        out[e] = (beyond > -1e-9 * side * np.hypot(dx - cx, dy - cy)).any()
    return out


def _reflex(ring: np.ndarray, nudge: float) -> tuple[np.ndarray, np.ndarray]:
    """The reflex vertices of a ring with free space on its left, each moved ``nudge`` into free
    space along the bisector of its edges' normals, and (K, 6) each one's corner and the ring's
    vertices before and after it."""
    prev, nxt = np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0)
    d1 = ring - prev
    d2 = nxt - ring
    d1 /= np.hypot(*d1.T)[:, None]
    d2 /= np.hypot(*d2.T)[:, None]
    turn = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    normal = np.stack([-d1[:, 1] - d2[:, 1], d1[:, 0] + d2[:, 0]], axis=1)
    normal /= np.hypot(*normal.T)[:, None]
    keep = turn < 0   # a right turn with free space on the left: a reflex corner of free space
    return ring[keep] + nudge * normal[keep], np.hstack([ring, prev, nxt])[keep]


@functools.lru_cache(maxsize=32)
def free_space(side: float, area: Vertices, obstacles: tuple[Vertices, ...],
               resolution: int) -> FreeSpace:
    """The :class:`FreeSpace` of these fields, built once and shared (scenarios are frozen)."""
    return FreeSpace(side, area, obstacles, resolution)


def check_world(side: float, area: Vertices, obstacles: tuple[Vertices, ...],
                allow_disconnected: bool) -> None:
    """Errors for a world whose area leaves Q, whose obstacles leave no free space, or cut it
    into pieces (unless ``allow_disconnected``)."""
    xs, ys = zip(*area)
    tol = 1e-9 * side
    if min(xs) < -tol or min(ys) < -tol or max(xs) > side + tol or max(ys) > side + tol:
        raise ValueError(f"area must lie inside Q = [0, {side}]² (the grid's square); its "
                         f"vertices span x {min(xs)}…{max(xs)}, y {min(ys)}…{max(ys)}")
    shape = Polygon(area)
    if obstacles:
        shape = shape.difference(unary_union([Polygon(o) for o in obstacles]))
    if shape.is_empty or shape.area <= 0:
        raise ValueError("obstacles cover the whole area: no free space is left")
    pieces = len(shape.geoms) if isinstance(shape, MultiPolygon) else 1
    if pieces > 1 and not allow_disconnected:
        raise ValueError(f"obstacles cut the free space into {pieces} pieces that no robot can "
                         f"cross between; set allow_disconnected=True if that is intended")

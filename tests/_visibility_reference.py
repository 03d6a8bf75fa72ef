"""An independent reference for free-space shortest paths and the geodesic partition.

Written for the tests with plain numpy and scipy: it shares no code with
:mod:`tocc_env.geometry` or :mod:`tocc_env.geodesic`. shapely only builds the free space (area
minus the union of the obstacles) and tests points against it.

How it works:

* The boundary is every ring of every piece of the free space: its edges, and *all* of its
  corners (not only the reflex ones). Each corner is moved a hair (``nudge``, 1e-9 of the side by
  default) along the bisector of its two edges, to whichever side shapely says is free; those
  moved corners are the graph's vertices.
* A segment is blocked where it properly crosses a boundary edge, or where it passes within a
  tiny tolerance (1e-12 of the side) of an unmoved corner: a line that runs exactly through a
  corner (a cell centre and two grid-aligned corners on one diagonal, say) is treated as blocked,
  which costs at most a path through the moved corner next to it, a nudge longer.
* Dijkstra (scipy.sparse.csgraph) runs over the visibility graph of {sources, vertices}; a target
  q is then reached straight where it is in sight of the source, else through the vertex u in
  sight of q that minimises ``dist(source → u) + ‖u − q‖``. The first vertex of that path
  (``q`` itself where it is in sight) comes from Dijkstra's predecessors.

:func:`Reference.partition` computes, from those distances at the free cell centres, the labels,
masses, centroids, time costs, marginals, mean times and the gradient
``Σ_{q∈V_i} (2 t_i / v_i) (p_i − w_i(q)) / ‖p_i − w_i(q)‖ ψ h²`` of the geodesic partition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
import shapely.affinity
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import MultiPolygon, Polygon
from shapely.ops import unary_union

_CHUNK = 400_000  # segment × edge pairs per numpy block


@dataclass
class RefStats:
    labels: np.ndarray      # (n, n) int, −1 where not free or unreachable
    mass: np.ndarray        # (N,)
    centroid: np.ndarray    # (N, 2)
    cost: np.ndarray        # (N,)
    marginal: np.ndarray    # (N,)
    mean_time: np.ndarray   # (N,)
    gradient: np.ndarray    # (N, 2)
    times: np.ndarray       # (N, G) arrival times at the free cell centres (inf where inactive)


class Reference:
    """The free space of (side, area, obstacles) and its shortest paths, computed naively."""

    def __init__(self, side, area, obstacles=(), resolution=100, *, nudge=1e-9,
                 all_corners=True):
        self.side = float(side)
        self.resolution = int(resolution)
        area = [(0.0, 0.0), (side, 0.0), (side, side), (0.0, side)] if area is None else area
        shape = Polygon(area)
        if obstacles:
            shape = shape.difference(unary_union([Polygon(o) for o in obstacles]))
        self.shape = shape
        parts = list(shape.geoms) if isinstance(shape, MultiPolygon) else [shape]
        edges, corners, nodes, reflex = [], [], [], []
        for part in parts:
            if part.is_empty:
                continue
            for ring in (part.exterior, *part.interiors):
                xy = np.asarray(ring.coords, dtype=float)[:-1]
                edges.append(np.hstack([xy, np.roll(xy, -1, axis=0)]))
                corners.append(xy)
                moved, is_reflex = self._moved(xy, nudge * self.side)
                nodes.append(moved)
                reflex.append(is_reflex)
        self.edges = np.vstack(edges)
        self.corners = np.vstack(corners)
        sizes = [len(c) for c in corners]
        first = np.repeat(np.cumsum([0, *sizes[:-1]]), sizes)
        k = np.arange(len(self.corners))
        self._next = first + (k - first + 1) % np.repeat(sizes, sizes)
        assert np.array_equal(self.edges[:, 2:], self.corners[self._next])
        #: (K,) whether each corner of free space is reflex (its free angle above 180°)
        self.reflex = np.concatenate(reflex)
        moved = np.vstack(nodes)
        self.reflex_corners = self.corners[self.reflex]
        #: the graph's vertices: every corner, moved into free space (reflex ones only if not
        #: ``all_corners``: a shortest path never bends at a convex corner)
        self.vertices = moved if all_corners else moved[self.reflex]
        self.tol = 1e-12 * self.side
        h = self.side / self.resolution
        self.h = h
        c = (np.arange(self.resolution) + 0.5) * h
        X, Y = np.meshgrid(c, c)   # X[iy, ix] = centre x of cell (iy, ix)
        self.mask = shapely.contains_xy(self.shape, X, Y)
        self.cells = np.stack([X[self.mask], Y[self.mask]], axis=1)   # free centres, row-major

    @classmethod
    def from_scenario(cls, scenario, **kw):
        return cls(scenario.side, scenario.area, scenario.obstacles, scenario.resolution, **kw)

    def _moved(self, ring, nudge):
        """The ring's corners moved ``nudge`` into free space along their edges' bisector, and
        whether each is reflex."""
        prev, nxt = np.roll(ring, 1, axis=0), np.roll(ring, -1, axis=0)
        a = prev - ring
        b = nxt - ring
        a /= np.hypot(a[:, 0], a[:, 1])[:, None]
        b /= np.hypot(b[:, 0], b[:, 1])[:, None]
        d = a + b
        flat = np.hypot(d[:, 0], d[:, 1]) < 1e-12
        d[flat] = np.stack([-a[flat, 1], a[flat, 0]], axis=1)
        d /= np.hypot(d[:, 0], d[:, 1])[:, None]
        out, reflex = [], []
        for v, u, ea, eb, straight in zip(ring, d, a, b, flat):
            inside, outside = v + nudge * u, v - nudge * u
            # The free wedge at the corner: a point a little way along the chord between the two
            # edges lies in free space exactly when the corner is convex (< 180°) for it; a
            # straight one (180°) is no corner a path bends at.
            chord = v + 1e-6 * self.side * (ea + eb) / 2
            convex = bool(straight or shapely.contains_xy(self.shape, *chord))
            if shapely.contains_xy(self.shape, *inside):
                out.append(inside)
            elif shapely.contains_xy(self.shape, *outside):
                out.append(outside)
            else:
                raise AssertionError(f"reference: no free side at corner {v}")
            reflex.append(not convex)
        return np.array(out).reshape(-1, 2), np.array(reflex, dtype=bool)

    # -- sight ---------------------------------------------------------------------------------

    def blocked(self, a, b):
        """(M,) bool: whether segment a[m] → b[m] leaves free space (see the module docstring)."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        M = len(a)
        out = np.zeros(M, dtype=bool)
        step = max(1, _CHUNK // len(self.edges))
        # Edge e runs from corner e to corner nxt[e] (the rings were laid out corner by corner).
        cx, cy = self.edges[:, 0][None, :], self.edges[:, 1][None, :]
        sx = (self.edges[:, 2] - self.edges[:, 0])[None, :]
        sy = (self.edges[:, 3] - self.edges[:, 1])[None, :]
        nxt = self._next
        for s in range(0, M, step):
            ax, ay = a[s:s + step, :1], a[s:s + step, 1:]
            dx, dy = b[s:s + step, :1] - ax, b[s:s + step, 1:] - ay
            rx, ry = cx - ax, cy - ay                  # a → corner e
            o1 = dx * ry - dy * rx                     # which side of a→b corner e is on
            o2 = o1[:, nxt]                            # … and corner e + 1
            o3 = sy * rx - sx * ry                     # which side of edge e a is on
            o4 = o3 + (sx * dy - sy * dx)              # … and b
            hit = ((o1 * o2 < 0) & (o3 * o4 < 0)).any(axis=1)
            # Passing within tol of a corner (|o1| ≤ tol·‖b − a‖ there, and the corner's
            # projection on a→b within the segment): blocked.
            L2 = dx * dx + dy * dy
            near = (np.abs(o1) <= self.tol * np.sqrt(L2)) & (L2 > 0)   # a point sees itself
            m, e = np.nonzero(near)
            if m.size:
                t = rx[m, e] * dx[m, 0] + ry[m, e] * dy[m, 0]
                touch = (t >= 0) & (t <= L2[m, 0])
                hit[m[touch]] = True
            out[s:s + step] = hit
        return out

    def sight(self, points, targets):
        """(P, T) bool: whether targets[t] is in sight of points[p]."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        targets = np.asarray(targets, dtype=float).reshape(-1, 2)
        P, T = len(points), len(targets)
        a = np.repeat(points, T, axis=0)
        b = np.tile(targets, (P, 1))
        return ~self.blocked(a, b).reshape(P, T)

    # -- distances -----------------------------------------------------------------------------

    def distances(self, sources, targets):
        """Shortest free-space path lengths (S, T) from each source to each target, and the
        first corner of each path (S, T, 2) (the target itself where it is in sight)."""
        src = np.asarray(sources, dtype=float).reshape(-1, 2)
        tgt = np.asarray(targets, dtype=float).reshape(-1, 2)
        S, V = len(src), len(self.vertices)
        nodes = np.vstack([src, self.vertices])
        # Graph edges: source–vertex and vertex–vertex pairs in sight (no source–source ones, so
        # the first node after a source is a corner).
        vv = self.sight(self.vertices, self.vertices)
        sv = self.sight(src, self.vertices)
        rows, cols, w = [], [], []
        i, j = np.nonzero(np.triu(vv, 1))
        rows.append(i + S)
        cols.append(j + S)
        i, j = np.nonzero(sv)
        rows.append(i)
        cols.append(j + S)
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        w = np.hypot(*(nodes[rows] - nodes[cols]).T)
        graph = coo_matrix((w, (rows, cols)), shape=(S + V, S + V)).tocsr()
        dist, pred = dijkstra(graph, directed=False, indices=np.arange(S),
                              return_predecessors=True)
        to_vertex = dist[:, S:]                     # (S, V)
        first = np.empty((S, V), dtype=int)         # first vertex index on the path s → v
        for s in range(S):
            for v in range(V):
                node = v + S
                if not np.isfinite(dist[s, node]):
                    first[s, v] = -1
                    continue
                while pred[s, node] != s:
                    node = pred[s, node]
                first[s, v] = node - S
        direct = self.sight(src, tgt)                                       # (S, T)
        seen = self.sight(self.vertices, tgt)                               # (V, T)
        leg = np.where(seen, np.hypot(*(self.vertices[:, None, :] - tgt[None, :, :]).transpose(
            2, 0, 1)), np.inf)                                              # (V, T)
        out = np.empty((S, len(tgt)))
        w_first = np.empty((S, len(tgt), 2))
        for s in range(S):
            via = to_vertex[s][:, None] + leg                                # (V, T)
            u = np.argmin(via, axis=0) if V else np.zeros(len(tgt), dtype=int)
            d_via = via[u, np.arange(len(tgt))] if V else np.full(len(tgt), np.inf)
            d_dir = np.hypot(*(tgt - src[s]).T)
            use_direct = direct[s]
            out[s] = np.where(use_direct, d_dir, d_via)
            fv = first[s, u] if V else np.zeros(len(tgt), dtype=int)
            corner = self.vertices[np.maximum(fv, 0)] if V else tgt
            w_first[s] = np.where(use_direct[:, None], tgt, corner)
        return out, w_first

    def distance(self, a, b):
        return float(self.distances(a, b)[0][0, 0])

    # -- the partition -------------------------------------------------------------------------

    def partition(self, positions, speeds, density, active=None):
        """The geodesic partition of ``density`` (n, n) at the free cell centres."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)
        v = np.asarray(speeds, dtype=float)
        N = len(pos)
        act = np.ones(N, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        key = pos.tobytes()
        if getattr(self, "_last", (None,))[0] != key:   # the same robots, another density
            self._last = (key, *self.distances(pos, self.cells))
        dist, w = self._last[1:]                                     # (N, G), (N, G, 2)
        t = dist / v[:, None]
        t[~act] = np.inf
        psi = np.asarray(density, dtype=float)[self.mask] * self.h * self.h
        t2 = t * t
        best = np.argmin(t2, axis=0)                                 # ties: lowest index
        g = np.arange(t2.shape[1])
        tb2 = t2[best, g]
        reach = np.isfinite(tb2)
        lab = np.where(reach, best, -1)
        labels = np.full(self.mask.shape, -1, dtype=int)
        labels[self.mask] = lab
        mass = np.zeros(N)
        mx = np.zeros(N)
        my = np.zeros(N)
        cost = np.zeros(N)
        mt = np.zeros(N)
        marg = np.zeros(N)
        grad = np.zeros((N, 2))
        second = np.partition(t2, 1, axis=0)[1] if N > 1 else np.full(t2.shape[1], np.inf)
        for i in range(N):
            own = lab == i
            p = psi[own]
            mass[i] = p.sum()
            mx[i] = (p * self.cells[own, 0]).sum()
            my[i] = (p * self.cells[own, 1]).sum()
            cost[i] = (p * tb2[own]).sum()
            mt[i] = (p * np.sqrt(tb2[own])).sum()
            with np.errstate(invalid="ignore"):
                marg[i] = (p * (second[own] - tb2[own])).sum() if own.any() else 0.0
            u = pos[i] - w[i, own]
            norm = np.hypot(u[:, 0], u[:, 1])
            ok = norm > 0
            coef = np.where(ok, 2 * t[i, own] / v[i] * p / np.where(ok, norm, 1.0), 0.0)
            grad[i] = (coef[:, None] * u).sum(axis=0)
        centroid = pos.copy()
        has = mass > 0
        centroid[has, 0] = mx[has] / mass[has]
        centroid[has, 1] = my[has] / mass[has]
        if act.sum() == 1:
            marg[np.flatnonzero(act)[0]] = np.inf
        return RefStats(labels, mass, centroid, cost, marg, mt, grad, t)


# -- worlds the tests share -------------------------------------------------------------------

SQUARE = ((20.0, 20.0), (40.0, 20.0), (40.0, 40.0), (20.0, 40.0))
TRIANGLE = ((60.0, 10.0), (85.0, 15.0), (70.0, 38.0))
L_SHAPE = ((15.0, 55.0), (55.0, 55.0), (55.0, 63.0), (25.0, 63.0), (25.0, 90.0), (15.0, 90.0))
#: a U-shaped area: a 100 × 100 square with a 40 × 70 notch cut from the top
U_AREA = ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (70.0, 100.0), (70.0, 30.0), (30.0, 30.0),
          (30.0, 100.0), (0.0, 100.0))

WORLDS = {
    "square": {"obstacles": (SQUARE,)},
    "triangle": {"obstacles": (TRIANGLE,)},
    "L": {"obstacles": (L_SHAPE,)},
    "mixed": {"obstacles": (SQUARE, TRIANGLE, L_SHAPE,
                             ((70.0, 60.0), (90.0, 62.0), (88.0, 80.0), (72.0, 78.0)))},
    # the diagonal y = x through the cell centres runs exactly through two corners of each square
    "diagonal": {"obstacles": (((20.0, 20.0), (30.0, 20.0), (30.0, 30.0), (20.0, 30.0)),
                                ((50.0, 50.0), (60.0, 50.0), (60.0, 60.0), (50.0, 60.0)))},
    "U": {"area": U_AREA},
    "U+obstacle": {"area": U_AREA, "obstacles": (((10.0, 40.0), (22.0, 40.0), (22.0, 70.0),
                                                (10.0, 70.0)),
                                               ((45.0, 8.0), (55.0, 8.0), (50.0, 22.0)))},
}


def random_rectangles(rng, k=6, side=100.0, gap=3.0):
    """``k`` axis-aligned rectangles at random (non-grid) coordinates, at least ``gap`` apart and
    from Q's edges, so the free space stays one piece; some are rotated by a random angle."""
    rects = []
    boxes = []
    tries = 0
    while len(rects) < k and tries < 2000:
        tries += 1
        w, hgt = rng.uniform(0.05, 0.2, 2) * side
        x0 = rng.uniform(gap, side - gap - w)
        y0 = rng.uniform(gap, side - gap - hgt)
        box = Polygon([(x0, y0), (x0 + w, y0), (x0 + w, y0 + hgt), (x0, y0 + hgt)])
        if rng.uniform() < 0.4:
            box = shapely.affinity.rotate(box, float(rng.uniform(0, 90)), origin="centroid")
            if not box.buffer(-1e-9).within(Polygon([(gap, gap), (side - gap, gap),
                                                     (side - gap, side - gap),
                                                     (gap, side - gap)])):
                continue
        if any(box.distance(b) < gap for b in boxes):
            continue
        boxes.append(box)
        rects.append(tuple((float(x), float(y)) for x, y in np.asarray(box.exterior.coords)[:-1]))
    return tuple(rects)


def free_points(reference, rng, count, margin=0.0):
    """``count`` random points of the reference's free space (at least ``margin`` from walls)."""
    out = []
    region = reference.shape.buffer(-margin) if margin else reference.shape
    while len(out) < count:
        p = rng.uniform(0, reference.side, (4 * count, 2))
        out.extend(p[shapely.contains_xy(region, p[:, 0], p[:, 1])])
    return np.array(out[:count])

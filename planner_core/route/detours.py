"""Detours: shortest collision-free polylines around the structure, for segments that are not safe
straight (A* on a clearance grid by dijkstra3d, then string pulling with certified segments)."""

from __future__ import annotations

import time

import dijkstra3d
import numpy as np
from scipy import ndimage

from ..safety import SafetyModel

# grid searches per plan: a deterministic bound on the detour stage
DETOUR_SEARCHES_TOTAL = 3000
# a blocked cell costs more than any path through free cells of a grid this size could
BLOCKED_WEIGHT = 1e9


class DetourPlanner:
    """Shortest collision-free polylines on a clearance grid (A*, 26-neighbour), then shortcut
    with certified straight segments. The grid is built on first use."""

    def __init__(self, safety: SafetyModel, bounds: np.ndarray, margin: float, cells_long_side: int = 72):
        self.safety = safety
        self.bounds = np.asarray(bounds, dtype=np.float64)
        self.margin = margin
        self.cells = cells_long_side
        self.free = None
        self.refined = False
        self._field = None
        self._open_air = None
        self._in_open_air: dict[tuple, bool] = {}
        # bounded planning time: past the budget, unreachable viewpoints are dropped, not searched
        self.deadline = None
        self.budget_exhausted = False
        self.searches_left = DETOUR_SEARCHES_TOTAL

    def _build(self, exact_band: bool = False):
        """Free cells: the safety model's certified clearance bound at every cell centre is at least
        the safe distance plus half a cell diagonal (so every step to a neighbour is safe)."""
        lo = self.bounds[0] - self.margin
        hi = self.bounds[1] + self.margin
        lo[2] = max(lo[2], self.safety.min_z)
        h = max(self.safety.occupancy.voxel, float(np.max(hi - lo)) / self.cells)
        shape = np.maximum(2, np.ceil((hi - lo) / h).astype(int) + 1)
        self.lo, self.h, self.shape = lo, h, shape
        centres = lo + np.indices(shape).reshape(3, -1).T * h
        need = self.safety.safe_distance + h * np.sqrt(3) / 2.0
        lb = self.safety.lower_bound(centres)
        flyable = (centres[:, 2] >= self.safety.min_z) & ~self.safety.occupied(centres)
        # (issue 13) and under the altitude ceiling, where a step to a neighbour reaches h * sqrt(2) farther out
        flyable &= self.safety.under_ceiling(centres, zone_margin=h * np.sqrt(2.0))
        free = (lb >= need) & flyable
        # near the structure the bound is loose by up to a voxel diagonal: measure those cells exactly
        band = np.nonzero(~free & flyable)[0]
        self.refined = exact_band
        if exact_band and len(band):
            free[band] = self.safety.distance(centres[band], need + 1e-9) >= need
        self.free = free.reshape(shape)
        # connected free space: a search between different components fails at once
        self.component, _ = ndimage.label(self.free, structure=np.ones((3, 3, 3), bool))
        self._field = None
        self._open_air = None
        self._in_open_air = {}

    def _cells(self, points: np.ndarray) -> np.ndarray:
        """The nearest grid cell of each point (k, 3), clipped to the grid."""
        return np.clip(np.round((points - self.lo) / self.h).astype(int), 0, self.shape - 1)

    def _cell(self, p):
        return tuple(self._cells(p))

    def _anchor(self, p):
        """A free cell reachable from p by a certified straight segment."""
        c = np.array(self._cell(p))
        r = 4
        lo = np.maximum(c - r, 0)
        hi = np.minimum(c + r + 1, self.shape)
        box = np.indices(hi - lo).reshape(3, -1).T + lo
        box = box[self.free[box[:, 0], box[:, 1], box[:, 2]]]
        if len(box) == 0:
            return None
        cen = self.lo + box * self.h
        order = np.argsort(np.linalg.norm(cen - p, axis=1))[:24]
        # nearest first, a few at a time: the first certified one is the answer
        for k in range(0, len(order), 6):
            batch = order[k:k + 6]
            ok = self.safety.segments_clear(np.broadcast_to(p, (len(batch), 3)), cen[batch])
            if ok.any():
                return tuple(box[batch[int(np.argmax(ok))]])
        return None

    def _via(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """One intermediate waypoint around the structure: the midpoint pushed out horizontally away
        from the structure's vertical axis, or lifted over the top. Cheap, and enough for most chords."""
        centre = (self.bounds[0] + self.bounds[1]) / 2.0
        mid = (a + b) / 2.0
        out = mid - centre
        out[2] = 0.0
        n = np.linalg.norm(out)
        out = out / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
        radius = float(np.linalg.norm(self.bounds[1, :2] - self.bounds[0, :2])) / 2.0
        cands = [mid + out * k * self.margin / 2.0 for k in (1, 2, 3)]
        top = self.bounds[1, 2] + self.safety.safe_distance * 2.0
        cands += [np.array([mid[0], mid[1], top]), centre + out * (radius + self.margin)]
        cands = np.array(cands)
        ok = self.safety.points_ok(cands)
        for m in cands[ok]:
            if self.safety.segments_clear(np.array([a, m]), np.array([m, b])).all():
                return m[None]
        return None

    def reachable_from(self, origin: np.ndarray):
        """A test of points: True where the grid's free space joins the point to `origin` (a pocket
        between legs or under a tank that no detour reaches is False)."""
        if self.free is None:
            self._build()
        start = self._anchor(np.asarray(origin, dtype=np.float64))
        if start is None:
            return lambda points: np.ones(len(points), bool)
        comp = self.component[start]

        def test(points: np.ndarray) -> np.ndarray:
            return self._components(points) == comp
        return test

    def _components(self, points: np.ndarray) -> np.ndarray:
        """The free component (label) each point joins, 0 where none: a point whose nearest cell is free
        lies in that cell's cube, all of it clear (the cell's margin), so it joins that cell; the others
        by a certified segment to a free cell near them (_anchor)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        cells = self._cells(points)
        out = self.component[cells[:, 0], cells[:, 1], cells[:, 2]].astype(np.int64)
        for k in np.nonzero(~self.free[cells[:, 0], cells[:, 1], cells[:, 2]])[0]:
            c = self._anchor(points[k])
            out[k] = 0 if c is None else int(self.component[c])
        return out

    def in_open_air(self, p: np.ndarray) -> bool:
        """Whether p joins the grid's largest free component (the air around the structure) by a
        certified straight segment; False in a pocket, a closed hollow, or where no free cell is near."""
        if self.free is None:
            self._build()
        if self._open_air is None:
            sizes = np.bincount(self.component.ravel())
            sizes[0] = 0            # label 0: blocked cells
            self._open_air = int(np.argmax(sizes))
        key = tuple(np.asarray(p, dtype=np.float64).tolist())
        if key not in self._in_open_air:     # asked again of the same stops as a run of failures grows
            self._in_open_air[key] = int(self._components(np.asarray(key))[0]) == self._open_air
        return self._in_open_air[key]

    def find(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """Intermediate waypoints (k, 3) of a safe polyline a -> ... -> b, or None."""
        if self.searches_left <= 0 or (self.deadline is not None and time.perf_counter() > self.deadline):
            self.budget_exhausted = True
            return None
        via = self._via(a, b)
        if via is not None:
            return via
        if self.free is None:
            self._build()
        cells = self._search(a, b)
        if cells is None and not self.refined:
            # the conservative grid closes narrow passages: measure the band near the structure once
            self._build(exact_band=True)
            cells = self._search(a, b)
        if cells is None:
            return None
        poly = np.vstack([a, self.lo + np.array(cells, dtype=np.float64) * self.h, b])
        return self._shortcut(poly)

    def _search(self, a, b):
        s, g = self._anchor(a), self._anchor(b)
        if s is None or g is None or self.component[s] != self.component[g]:
            return None
        return self._astar(s, g)

    def _astar(self, s, g):
        """A* on the grid (dijkstra3d, C++: 26 neighbours, Euclidean steps, chessboard heuristic), with
        blocked cells weighted past any free path: s and g are in one free component, so the shortest
        path never uses them. (In C++ because a Python A* was too slow when the goal was far.)"""
        if self._field is None:
            self._field = np.where(self.free, np.float32(1.0), np.float32(BLOCKED_WEIGHT))
        self.searches_left -= 1
        path = dijkstra3d.dijkstra(self._field, s, g, connectivity=26, compass=True, anisotropy=(1.0, 1.0, 1.0))
        if len(path) == 0 or not self.free[tuple(np.asarray(path, dtype=np.int64).T)].all():
            return None
        return [tuple(int(v) for v in c) for c in path]

    def _shortcut(self, poly: np.ndarray) -> np.ndarray | None:
        """Greedy string pulling: from each kept point jump to the farthest point with a certified segment."""
        keep = [0]
        i = 0
        n = len(poly)
        while i < n - 1:
            cand = np.arange(n - 1, i, -1)
            ok = self.safety.segments_clear(np.broadcast_to(poly[i], (len(cand), 3)), poly[cand])
            j = int(cand[np.argmax(ok)]) if ok.any() else None
            if j is None:
                return None
            keep.append(j)
            i = j
        return poly[keep[1:-1]]

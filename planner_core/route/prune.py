"""Pruning: the route's stops that add nothing to the coverage go."""

from __future__ import annotations

import heapq
from typing import Callable

import numpy as np

from ..safety import SafetyModel
from .stops import Stop

# bypasses certified in one batch (a call's fixed cost is shared): those of the stop asked
# about and of the stops next in line, each with the bypasses its neighbours get as the stops about it go
BYPASS_BATCH = 24
BYPASS_DEPTH = 3


class _SeenTwice:
    """The paper's pruning book: a photo may go when another kept photo sees each of its facets."""

    def __init__(self, stops: list[Stop], seen_of: Callable[[int], np.ndarray], n_facets: int):
        self.seen_of = seen_of
        self.counts = np.zeros(n_facets, dtype=np.int64)
        for st in stops:
            if st.vp is not None:
                self.counts[seen_of(st.vp)] += 1

    def redundant(self, vp: int) -> bool:
        seen = self.seen_of(vp)
        return len(seen) == 0 or self.counts[seen].min() >= 2

    def remove(self, vp: int) -> None:
        self.counts[self.seen_of(vp)] -= 1


def _heap_smallest(heap: list, k: int) -> list:
    """heapq.nsmallest(k, heap) of a list that is a heap, in O(k log k) (a walk down from the root)
    instead of a pass over the whole heap: the pruning asks it once per bypass batch, of a heap as long
    as the route."""
    out, frontier = [], [(heap[0], 0)] if heap else []
    while frontier and len(out) < k:
        item, i = heapq.heappop(frontier)
        out.append(item)
        for c in (2 * i + 1, 2 * i + 2):
            if c < len(heap):
                heapq.heappush(frontier, (heap[c], c))
    return out


def _bypasses_about(k: int, prev: np.ndarray, nxt: np.ndarray, depth: int) -> list[tuple[int, int]]:
    """The bypass of stop k, (prev, next), and those of the stops about it as up to `depth` of them go:
    (i-th stop back, m-th stop ahead) for i + m <= depth + 1 (-1 past the ends)."""
    back, fwd = [int(prev[k])], [int(nxt[k])]
    for _ in range(depth - 1):
        back.append(int(prev[back[-1]]) if back[-1] >= 0 else -1)
        fwd.append(int(nxt[fwd[-1]]) if fwd[-1] >= 0 else -1)
    return [(back[i], fwd[m]) for i in range(depth) for m in range(depth - i)]


def prune_route(stops: list[Stop], seen_of: Callable[[int], np.ndarray], n_facets: int, safety: SafetyModel,
                any_bypass: bool = False, views=None) -> tuple[list[Stop], int]:
    """Drop route stops that add nothing: a viewpoint every one of whose facets another kept
    viewpoint also sees, or a bare connection point. By default only where the straight bypass from
    its predecessor to its successor is certified safe (pruning never creates a detour); with
    `any_bypass`, whatever the bypass, leaving its certification (or detour) to the route's
    finalize: in racks of plates the kept redundant stops are most of the path. The stop whose removal shortens the path
    most goes first (a lazy max-heap of savings). `views(stops)`, when given, keeps the book of what
    each photo adds instead (camera.KeptViews: every facet keeps its min_views views). Returns (stops,
    viewpoints removed)."""
    n = len(stops)
    if n < 3:
        return stops, 0
    pts = np.array([s.point for s in stops])
    book = views(stops) if views is not None else _SeenTwice(stops, seen_of, n_facets)
    prev = np.arange(n) - 1
    nxt = np.arange(n) + 1
    nxt[-1] = -1
    removed = np.zeros(n, bool)
    version = np.zeros(n, dtype=np.int64)
    n_vp_removed = 0

    def saving(j):
        a, b = prev[j], nxt[j]
        if a < 0 and b < 0:
            return 0.0
        if a < 0:
            return float(np.linalg.norm(pts[b] - pts[j]))
        if b < 0:
            return float(np.linalg.norm(pts[j] - pts[a]))
        return float(np.linalg.norm(pts[j] - pts[a]) + np.linalg.norm(pts[b] - pts[j]) - np.linalg.norm(pts[b] - pts[a]))

    def redundant(j):
        return stops[j].vp is None or book.redundant(stops[j].vp)

    heap = [(-saving(j), 0, j) for j in range(n)]
    heapq.heapify(heap)
    clear: dict[tuple[int, int], bool] = {}   # certified bypasses, by (predecessor, successor)

    def bypass_clear(j):
        a, b = int(prev[j]), int(nxt[j])
        if (a, b) not in clear:
            # the pairs asked for later are mostly those of the stops next in line and their neighbours
            # once they go; the ones whose neighbours change otherwise are never used
            ahead = [j] + [k for _, ver, k in _heap_smallest(heap, BYPASS_BATCH) if not removed[k] and ver == version[k]]
            todo = [e for k in ahead for e in _bypasses_about(k, prev, nxt, BYPASS_DEPTH)]
            todo = [e for e in dict.fromkeys(todo) if e[0] >= 0 and e[1] >= 0 and e not in clear]
            ok = safety.segments_clear(pts[[e[0] for e in todo]], pts[[e[1] for e in todo]])
            clear.update(zip(todo, ok.tolist()))
        return clear[(a, b)]

    while heap:
        _, ver, j = heapq.heappop(heap)
        if removed[j] or ver != version[j] or not redundant(j):
            continue
        a, b = prev[j], nxt[j]
        if not any_bypass and a >= 0 and b >= 0 and not bypass_clear(j):
            continue
        if stops[j].vp is not None:
            book.remove(stops[j].vp)
            n_vp_removed += 1
        removed[j] = True
        if a >= 0:
            nxt[a] = b
        if b >= 0:
            prev[b] = a
        for k in (a, b):  # their savings changed
            if k >= 0:
                version[k] += 1
                heapq.heappush(heap, (-saving(k), int(version[k]), k))
    return [s for j, s in enumerate(stops) if not removed[j]], n_vp_removed

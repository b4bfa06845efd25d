"""Stage 6, reaching the coverage target (beyond the paper, which tuned d_curve and d_angle by hand).

Gap filling proposes a viewpoint for uncovered facets, d_view out along the facet normal (either
side: real meshes are badly wound) looking back at it, keeps the safe ones, and greedily adds the
candidate that sees the most still-uncovered facets, until the target or the time budget.
Pruning then drops viewpoints every one of whose facets another kept viewpoint also sees.
"""

from __future__ import annotations

import heapq
import time

import numpy as np

from .safety import SafetyModel
from .types import Viewpoints
from .visibility import VisibilityModel

BATCH_FACETS = 24
MAX_ROUNDS = 40   # the deterministic limit; the time budget is a safety valve
MIN_ROUND_GAIN = 0.001   # of the eligible facets
MIN_VIEWPOINT_GAIN = 0.0002   # of the eligible facets (at least 1): cgal_man: 874 m instead of 1142 m for 0.8 points


def gap_candidates(uncovered: np.ndarray, vertices: np.ndarray, faces: np.ndarray, view_distance: float,
                   safety: SafetyModel, rng: np.random.Generator) -> Viewpoints:
    """Safe viewpoints looking at a sample of uncovered facets: along the normal (either side) and
    tilted 35 degrees off it, at d_view, 0.6 d_view and 0.3 d_view, so facets in recesses (between
    legs, under arms) get a line of sight."""
    pick = uncovered if len(uncovered) <= BATCH_FACETS else rng.choice(uncovered, BATCH_FACETS, replace=False)
    tri = vertices[faces[pick]]
    centre = tri.mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(normal, axis=1, keepdims=True)
    good = nn[:, 0] > 1e-12
    centre, normal = centre[good], normal[good] / nn[good]
    helper = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normal, e1)
    tilt = np.radians(35.0)
    axes = [normal] + [np.cos(tilt) * normal + np.sin(tilt) * e for e in (e1, -e1, e2, -e2)]
    parts = []
    for dist in (view_distance, 0.6 * view_distance, 0.3 * view_distance):
        if dist <= safety.safe_distance:
            continue
        for side in (1.0, -1.0):
            for axis in axes:
                pos = centre + side * axis * dist
                ok = safety.points_ok(pos)
                if ok.any():
                    d = centre[ok] - pos[ok]
                    d /= np.linalg.norm(d, axis=1, keepdims=True)
                    k = int(ok.sum())
                    parts.append(Viewpoints(pos[ok], d, centre[ok], np.full(k, -1), np.zeros(k), np.zeros(k, int)))
    return Viewpoints.concat(parts)


def fill_gaps(covered: np.ndarray, eligible: np.ndarray, target: float, vis: VisibilityModel, safety: SafetyModel,
              view_distance: float, deadline: float, seed: int = 0) -> tuple[Viewpoints, list[np.ndarray], int]:
    """Greedy gap filling until the covered share of the `eligible` facets reaches `target`.
    `covered` (bool per facet) is updated in place. Returns the added viewpoints, their facet lists
    and how many rounds ran."""
    rng = np.random.default_rng(seed)
    n_eligible = max(1, int(eligible.sum()))

    def share():
        return (covered & eligible).sum() / n_eligible

    added, added_seen = [], []
    rounds = 0
    stale = 0
    # facets aimed at once and still unseen are not aimed at again (most are out of every safe line of
    # sight: in recesses, under overhangs), so each round tries new ones
    tried = np.zeros(len(covered), bool)
    # a round adding fewer than this many facets is unproductive; four in a row end the filling
    min_gain = max(1, int(MIN_ROUND_GAIN * n_eligible))
    # a viewpoint that adds fewer facets than this is not worth its flight
    min_pick = max(1, int(MIN_VIEWPOINT_GAIN * n_eligible))
    while share() < target and time.perf_counter() < deadline and stale < 4 and rounds < MAX_ROUNDS:
        rounds += 1
        uncovered = np.nonzero(~covered & eligible)[0]
        fresh = np.nonzero(~covered & eligible & ~tried)[0]
        if len(fresh) == 0:
            break
        pick = fresh if len(fresh) <= BATCH_FACETS else rng.choice(fresh, BATCH_FACETS, replace=False)
        tried[pick] = True
        before = int((covered & eligible).sum())
        cand = gap_candidates(pick, vis.vertices, vis.faces, view_distance, safety, rng)
        if len(cand) == 0:
            stale += 1
            continue
        # score the candidates by the uncovered facets they see (rays to those facets' vertices only),
        # then measure in full only the ones taken
        seen = vis.visible_facets(cand.position, cand.direction, among=uncovered)

        def gain():
            return np.array([int((~covered[s]).sum()) for s in seen])

        gains = gain()
        picked_any = False
        # lazy greedy within the batch: take the best, discount the rest, repeat
        while gains.size and gains.max() >= min_pick and share() < target:
            j = int(np.argmax(gains))
            full = vis.visible_facets(cand.position[j], cand.direction[j])[0]
            added.append(cand.take([j]))
            added_seen.append(full)
            covered[full] = True
            picked_any = True
            gains = gain()
            if time.perf_counter() >= deadline:
                break
        stale = 0 if picked_any and int((covered & eligible).sum()) - before >= min_gain else stale + 1
    return Viewpoints.concat(added), added_seen, rounds


def prune_route(stops: list, seen_of, n_facets: int, safety: SafetyModel) -> tuple[list, int]:
    """Drop route stops that add nothing: a viewpoint every one of whose facets another kept
    viewpoint also sees, or a bare connection point, but only where the straight bypass from its
    predecessor to its successor is certified safe (pruning never creates a detour). The stop
    whose removal shortens the path most goes first (a lazy max-heap of savings).
    Returns (stops, viewpoints removed)."""
    n = len(stops)
    if n < 3:
        return stops, 0
    pts = np.array([s.point for s in stops])
    counts = np.zeros(n_facets, dtype=np.int64)
    for st in stops:
        if st.vp is not None:
            counts[seen_of(st.vp)] += 1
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
        if stops[j].vp is None:
            return True
        seen = seen_of(stops[j].vp)
        return len(seen) == 0 or counts[seen].min() >= 2

    heap = [(-saving(j), 0, j) for j in range(n)]
    heapq.heapify(heap)
    while heap:
        _, ver, j = heapq.heappop(heap)
        if removed[j] or ver != version[j] or not redundant(j):
            continue
        a, b = prev[j], nxt[j]
        if a >= 0 and b >= 0 and not safety.segments_clear(pts[a][None], pts[b][None])[0]:
            continue
        if stops[j].vp is not None:
            counts[seen_of(stops[j].vp)] -= 1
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

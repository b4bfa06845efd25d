"""Stage 6, reaching the coverage target (beyond the paper, which tuned d_curve and d_angle by hand).

Gap filling proposes a viewpoint for uncovered facets, d_view out along the facet normal (either
side: real meshes are badly wound) looking back at it, keeps the safe ones, and greedily adds the
candidate that sees the most still-uncovered facets, until the target or the time budget.
Pruning then drops viewpoints every one of whose facets another kept viewpoint also sees.
"""

from __future__ import annotations

import time

import numpy as np

from .safety import SafetyModel
from .types import Viewpoints
from .visibility import VisibilityModel

BATCH_FACETS = 192


def gap_candidates(uncovered: np.ndarray, vertices: np.ndarray, faces: np.ndarray, view_distance: float,
                   safety: SafetyModel, rng: np.random.Generator) -> Viewpoints:
    pick = uncovered if len(uncovered) <= BATCH_FACETS else rng.choice(uncovered, BATCH_FACETS, replace=False)
    tri = vertices[faces[pick]]
    centre = tri.mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(normal, axis=1, keepdims=True)
    good = nn[:, 0] > 1e-12
    centre, normal = centre[good], normal[good] / nn[good]
    parts = []
    for dist in (view_distance, 0.5 * view_distance):
        for side in (1.0, -1.0):
            pos = centre + side * normal * dist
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
    while share() < target and time.perf_counter() < deadline and stale < 3:
        rounds += 1
        uncovered = np.nonzero(~covered & eligible)[0]
        cand = gap_candidates(uncovered, vis.vertices, vis.faces, view_distance, safety, rng)
        if len(cand) == 0:
            stale += 1
            continue
        seen = vis.visible_facets(cand.position, cand.direction)
        def gain():
            return np.array([int((~covered[s] & eligible[s]).sum()) for s in seen])

        gains = gain()
        picked_any = False
        # lazy greedy within the batch: take the best, discount the rest, repeat
        while gains.size and gains.max() > 0 and share() < target:
            j = int(np.argmax(gains))
            added.append(cand.take([j]))
            added_seen.append(seen[j])
            covered[seen[j]] = True
            picked_any = True
            gains = gain()
            if time.perf_counter() >= deadline:
                break
        stale = 0 if picked_any else stale + 1
    return Viewpoints.concat(added), added_seen, rounds


def redundant_order(seen: list[np.ndarray], n_facets: int, protect: np.ndarray | None = None) -> list[int]:
    """Viewpoints that can go without losing any covered facet, removed greedily fewest-facets first."""
    counts = np.bincount(np.concatenate(seen), minlength=n_facets) if seen and sum(map(len, seen)) else np.zeros(n_facets, int)
    order = np.argsort([len(s) for s in seen], kind="stable")
    removed = []
    for i in order:
        if protect is not None and protect[i]:
            continue
        s = seen[i]
        if len(s) == 0 or counts[s].min() >= 2:
            counts[s] -= 1
            removed.append(int(i))
    return removed

"""Camera-grade photo preselection: a greedy set multi-cover of the route's candidate photos.

The spiral's overlaps give many more photos than min_views per facet needs. Pruning them one by one
(route.prune_route with camera.KeptViews) keeps whatever its removal order leaves; choosing them
instead as a set multi-cover (each pick the photo adding most separate views toward min_views,
camera.MIN_SEPARATION_DEG apart, a tie to the earlier stop of the route) keeps far fewer, and gap
filling, pruning and certification then go on from those. The pick is by (photo, facet) pair: a pair
is useful while its facet lacks views and its line of sight is apart from the facet's views so far,
and a photo's gain is its useful pairs, updated only where a pick changed a facet's views.
"""

from __future__ import annotations

import math

import numpy as np

from .camera import MIN_SEPARATION_DEG, SightPairs, ViewTally, flat_ranges


class _Pairs:
    """The (photo, facet) pairs of the candidates, sorted by facet, with the views taken so far."""

    def __init__(self, sight: SightPairs, n_photos: int, centroids: np.ndarray, need: int):
        # the order of the pairs within a facet does not matter here: a pick adds one view per facet
        self.facet, self.photo, self.line = sight.facet, sight.photo, sight.line
        n = len(centroids)
        self.start, self.end = sight.spans(n)
        by_photo = np.argsort(self.photo, kind="stable")
        cut = np.searchsorted(self.photo[by_photo], np.arange(n_photos + 1))
        self.pairs_of = [by_photo[cut[i]:cut[i + 1]] for i in range(n_photos)]
        self.need = int(need)
        self.cos_sep = math.cos(math.radians(MIN_SEPARATION_DEG))
        self.count = np.zeros(n, np.int64)
        self.views = np.zeros((n, self.need, 3))   # a zero line is apart from every line
        self.useful = np.ones(len(self.facet), bool)
        self.gain = np.bincount(self.photo, minlength=n_photos).astype(np.int64)

    def tally(self, centroids: np.ndarray) -> ViewTally:
        """The views taken, as a camera.ViewTally (for gap filling to go on from)."""
        out = ViewTally(centroids, self.need)
        out.lines, out.count = self.views.copy(), self.count.copy()
        return out

    def take(self, p: int) -> None:
        """Photo p's useful pairs become views of their facets; the gains of the pairs of those facets
        are brought up to date."""
        mine = self.pairs_of[p]
        added = mine[self.useful[mine]]
        f = self.facet[added]
        self.views[f, self.count[f]] = self.line[added]
        self.count[f] += 1
        lengths = self.end[f] - self.start[f]
        pairs = flat_ranges(self.start[f], lengths)
        pairs = pairs[self.useful[pairs]]
        g = self.facet[pairs]
        # a useful pair was apart from its facet's views before: only the view just added can change that
        last = np.take(self.views.reshape(-1, 3), g * self.need + self.count[g] - 1, axis=0)
        dots = np.einsum("kj,kj->k", last, np.take(self.line, pairs, axis=0))
        still = (self.count[g] < self.need) & (dots <= self.cos_sep)
        lost = pairs[~still]
        self.useful[lost] = False
        self.gain -= np.bincount(self.photo[lost], minlength=len(self.gain))
        self.gain[p] = -1


def select_photos(positions: np.ndarray, seen: list[np.ndarray], centroids: np.ndarray, need: int,
                  eligible: np.ndarray, goal: float = 1.0, min_gain: int = 1,
                  sight: SightPairs | None = None) -> tuple[list[int], ViewTally]:
    """The photos (indices into `positions`, in the order given) a greedy set multi-cover takes: each
    pick the photo adding most views toward `need` (ties to the earlier one), until `goal` of the
    `eligible` facets have `need` views or no photo adds `min_gain` views; and the views they give
    (a ViewTally: the greedy count, as ViewTally.of those photos in the order picked). `sight`: the
    photos' SightPairs when already computed."""
    if sight is None:
        sight = SightPairs.of(positions, [np.asarray(s, dtype=np.int64) for s in seen], centroids)
    pairs = _Pairs(sight, len(positions), centroids, need)
    goal_count = goal * int(eligible.sum())
    chosen: list[int] = []
    while len(chosen) < len(positions):
        p = int(np.argmax(pairs.gain))
        if pairs.gain[p] < min_gain or int((pairs.count[eligible] >= need).sum()) >= goal_count:
            break
        pairs.take(p)
        chosen.append(p)
    return sorted(chosen), pairs.tally(centroids)

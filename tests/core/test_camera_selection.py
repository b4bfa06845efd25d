"""The camera-grade photo preselection (selection.select_photos) against a brute-force greedy set
multi-cover written with python loops, camera.ViewTally.of against adding the photos one by one, and the
cheapest-insertion start order the kept photos are also untangled from."""

from __future__ import annotations

import math

import numpy as np

from planner_core.camera import SightPairs, ViewTally
from planner_core.selection import select_photos

COS_SEP = math.cos(math.radians(5.0))


def _scene(seed: int, n_photos: int = 30, n_facets: int = 50):
    """Photos about facets near the origin, half of them within a fraction of a degree of another
    (so that the 5-degree rule decides many gains)."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.0, 1.0, size=(n_facets, 3))
    positions = rng.normal(size=(n_photos, 3)) * 12.0
    half = n_photos // 2
    positions[half:] = positions[:n_photos - half] + rng.normal(size=(n_photos - half, 3)) * 0.05
    seen = [np.sort(rng.choice(n_facets, int(rng.integers(0, 25)), replace=False)) for _ in range(n_photos)]
    return positions, seen, centres


def _unit(v):
    return v / np.linalg.norm(v)


def _brute_greedy(positions, seen, centres, need, eligible, goal):
    """Each round the photo adding most views (ties to the lower index), a view being a line of sight
    to a facet short of `need`, 5 degrees from each of its views so far; until `goal` of the eligible
    facets have `need` or no photo adds one."""
    views = {f: [] for f in range(len(centres))}

    def adds(p):
        return [f for f in seen[p] if len(views[f]) < need
                and all(_unit(positions[p] - centres[f]) @ v <= COS_SEP for v in views[f])]

    chosen = []
    while True:
        done = sum(len(views[f]) >= need for f in range(len(centres)) if eligible[f])
        if done >= goal * eligible.sum():
            break
        gains = [-1 if p in chosen else len(adds(p)) for p in range(len(positions))]
        best = int(np.argmax(gains))
        if gains[best] < 1:
            break
        for f in adds(best):
            views[f].append(_unit(positions[best] - centres[f]))
        chosen.append(best)
    return sorted(chosen), views


def test_selection_picks_as_the_brute_force_greedy():
    for seed in range(8):
        positions, seen, centres = _scene(seed)
        rng = np.random.default_rng(100 + seed)
        eligible = rng.random(len(centres)) < 0.8
        for need, goal in ((3, 1.0), (3, 0.6), (1, 1.0), (2, 0.9)):
            want, views = _brute_greedy(positions, seen, centres, need, eligible, goal)
            got, tally = select_photos(positions, seen, centres, need, eligible, goal)
            assert got == want, (seed, need, goal)
            assert tally.count.tolist() == [len(views[f]) for f in range(len(centres))]
            # what the chosen photos give, counted one photo at a time, is what the greedy built
            tally = ViewTally(centres, need)
            for p in got:
                tally.add(positions[p], seen[p])
            assert tally.count.tolist() == [len(views[f]) for f in range(len(centres))]


def test_short_of_the_goal_the_photos_left_out_add_no_view():
    """Where the goal is out of reach the cover runs until no photo adds a view (the planner then drops
    the rest before pruning): none of the photos left out adds one to the views the chosen give."""
    for seed in range(8):
        positions, seen, centres = _scene(seed)
        last = len(centres) - 1   # seen by one photo only: the goal is out of reach
        seen = [s[s != last] for s in seen]
        seen[0] = np.append(seen[0], last)
        eligible = np.ones(len(centres), bool)
        got, tally = select_photos(positions, seen, centres, 3, eligible, 1.0)
        assert tally.count[last] == 1, seed
        left = [p for p in range(len(positions)) if p not in got]
        assert left, seed
        assert all(tally.gain(positions[p], seen[p]) == 0 for p in left), seed


def test_selection_from_shared_pairs_picks_as_the_brute_force_greedy():
    """The preselection's setup taken from a larger set's lines of sight (SightPairs.among, as the plan
    shares the first pass's): a subset of the photos, given in a shuffled order, so that within a facet
    the pairs are not in the order given; the picks are the brute-force greedy's on that subset."""
    for seed in range(8):
        positions, seen, centres = _scene(seed, n_photos=40)
        rng = np.random.default_rng(200 + seed)
        subset = rng.permutation(40)[:25]
        shared = SightPairs.of(positions, seen, centres).among(subset)
        sub_pos, sub_seen = positions[subset], [seen[i] for i in subset]
        eligible = rng.random(len(centres)) < 0.8
        for need, goal in ((3, 1.0), (2, 0.7), (1, 1.0)):
            want, views = _brute_greedy(sub_pos, sub_seen, centres, need, eligible, goal)
            got, tally = select_photos(sub_pos, sub_seen, centres, need, eligible, goal, sight=shared)
            assert got == want, (seed, need, goal)
            assert tally.count.tolist() == [len(views[f]) for f in range(len(centres))]


def test_without_a_goal_no_candidate_adds_a_view_to_the_chosen():
    for seed in range(8):
        positions, seen, centres = _scene(seed)
        got, _ = select_photos(positions, seen, centres, 3, np.ones(len(centres), bool))
        tally = ViewTally.of(positions[got], [seen[p] for p in got], centres, 3)
        assert len(got) < len(positions)
        assert all(tally.gain(p, s) == 0 for p, s in zip(positions, seen)), seed


def test_tally_of_is_adding_one_by_one():
    for seed in range(20):
        positions, seen, centres = _scene(seed, n_photos=int(5 + seed), n_facets=40)
        for need in (1, 3):
            at_once = ViewTally.of(positions, seen, centres, need)
            one_by_one = ViewTally(centres, need)
            for p, s in zip(positions, seen):
                one_by_one.add(p, s)
            assert np.array_equal(at_once.count, one_by_one.count)
            assert np.allclose(at_once.lines, one_by_one.lines)


def test_insertion_order_straightens_a_zigzag():
    """Stops on a line given out of order come back in order along it (either way), each stop once."""
    from planner_core.route.stops import Stop, insertion_order
    xs = [0.0, 9.0, 1.0, 8.0, 2.0, 7.0, 3.0, 6.0, 4.0, 5.0]
    stops = [Stop(i, np.array([x, 0.0, 0.0])) for i, x in enumerate(xs)]
    out = insertion_order(stops)
    assert sorted(s.vp for s in out) == list(range(len(xs)))
    along = [s.point[0] for s in out]
    assert along == sorted(along) or along == sorted(along, reverse=True)

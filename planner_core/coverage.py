"""Stage 6, reaching the coverage target (beyond the paper, which tuned d_curve and d_angle by hand).

Gap filling searches, for a batch of uncovered facets, where each is in sight: rays cast out of the
facet's centre over the sphere of directions give the free lines of sight, and safe positions on them
from which all three corners are seen become candidates (so every candidate sees the facet it was
made for). The greedy choice adds the candidate that sees the most still-uncovered facets, until the
target, the round limit or the time budget; facets still unseen are searched again, more densely,
once every unseen facet has had its search. bench/coverage_ceiling.py measures what is attainable.
"""

from __future__ import annotations

import time

import numpy as np

from .params import PlanParams
from .safety import SafetyModel
from .types import Viewpoints
from .visibility import VisibilityModel

MAX_ROUNDS = 40   # the deterministic limit; the time budget is a safety valve
MIN_ROUND_GAIN = 0.0002   # of the eligible facets: a round is productive when it adds about one worthwhile viewpoint
# of the eligible facets (at least 1): below it a viewpoint's flight costs more path than its facets are worth
MIN_VIEWPOINT_GAIN = 0.0002
SIGHT_DIRECTIONS = 768   # rays out of an aimed facet's centre at its first search (about 7 degrees apart)
DENSER = 4               # each later search of a still-unseen facet casts this many times more rays
MAX_SEARCHES = 3         # searches per facet, each DENSER times the last: thin beams leave narrow windows
BATCH_FACETS = 64        # facets aimed at in a round of first searches
PER_FACET = 4            # candidates kept per aimed facet, for the greedy choice
SAFETY_TRIALS = 3        # positions per kept candidate that get the exact clearance test (the costly step)


def fibonacci_sphere(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5 ** 0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def sphere_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """The Fibonacci lattice turned at random, so that repeated searches do not cast the same rays."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return fibonacci_sphere(n) @ q


# how far the sight search got for a facet: the last test some candidate position of it passed
NO_ROOM, OUT_OF_VIEW, HIDDEN, UNSAFE, CUT_OFF, IN_SIGHT = 0, 1, 2, 3, 4, 5


def sight_search(aimed: np.ndarray, vis: VisibilityModel, safety: SafetyModel, view_distance: float,
                 rng: np.random.Generator, n_directions: int = SIGHT_DIRECTIONS,
                 per_facet: int = PER_FACET, reachable=None) -> tuple[Viewpoints, np.ndarray]:
    """Safe viewpoints from which each aimed facet is certainly seen, looking at its centre.

    Rays cast out of the facet's centre over the whole sphere (either side: real meshes are badly
    wound; rays into the solid stop at once) and along its normal find where the centre is in sight;
    positions on the free part of each ray at view_distance, 0.6 and 0.3 of it, and 2 and 1.25 x
    safe_distance (recesses: between legs, under arms) are kept when all three corners are within
    max_range and the cone, no corner is hidden and the position passes SafetyModel.points_ok. Up
    to `per_facet` of them per facet, farthest first, go to the greedy choice.

    Also returns, per aimed facet, how far its search got: NO_ROOM (no position on a free line of
    sight keeps safe_distance from the hit that ends it), OUT_OF_VIEW (positions with room, but from
    none are all three corners within max_range and the cone), HIDDEN (from those that have them, a
    corner is occluded), UNSAFE (corners seen, but every such position fails the clearance test),
    CUT_OFF (safe positions, but none that `reachable` (points -> bool, when given) joins to the route:
    a closed hollow, a pocket) or IN_SIGHT (a candidate was found)."""
    V, F = vis.vertices, vis.faces
    tri = V[F[aimed]]
    centre = tri.mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    m = len(aimed)
    sphere = sphere_directions(n_directions, rng)
    dirs = np.concatenate([np.broadcast_to(sphere, (m, n_directions, 3)), normal[:, None], -normal[:, None]], axis=1)
    k = dirs.shape[1]
    eps = 1e-5 * vis.caster.extent
    flat = dirs.reshape(-1, 3)
    t_free = vis.caster.first_hit(np.repeat(centre, k, axis=0) + flat * eps, flat).reshape(m, k)
    safe = safety.safe_distance
    dists = np.array([view_distance, 0.6 * view_distance, 0.3 * view_distance, 2.0 * safe, 1.25 * safe])
    dists = np.unique(dists[(dists > safe) & (dists <= vis.max_range)])
    # a position beyond the first hit has the centre hidden; one within safe_distance of that hit is unsafe
    fi, ri, di = np.nonzero(dists[None, None, :] <= t_free[:, :, None] - safe)
    reached = np.full(m, NO_ROOM, np.int8)
    if len(fi) == 0:
        return Viewpoints.empty(), reached
    reached[fi] = OUT_OF_VIEW   # room on some line of sight; next: all three corners in one view
    pos = centre[fi] + dirs[fi, ri] * dists[di][:, None]
    aim = -dirs[fi, ri]
    inside = vis.corners_in_view(tri[fi], pos, aim)
    fi, ri, di, pos, aim = fi[inside], ri[inside], di[inside], pos[inside], aim[inside]
    reached[fi] = HIDDEN
    # farther first (a wider view, nearer the spiral), the normal ray first among equals (the wall view
    # the spiral would have taken), at random otherwise; the cheap test first: corner rays (3 per position,
    # on the best two positions of each ray) before the exact clearance, measured on a few per facet only
    priority = dists[di] + safe * (ri >= n_directions) + 1e-3 * safe * rng.random(len(fi))
    keep = _best_per_group(fi * k + ri, 2, priority)
    fi, pos, aim, priority = fi[keep], pos[keep], aim[keep], priority[keep]
    hidden = vis.caster.occluded(np.repeat(pos, 3, axis=0), tri[fi].reshape(-1, 3), vis.end_margin).reshape(-1, 3)
    seen = ~hidden.any(axis=1)
    fi, pos, aim, priority = fi[seen], pos[seen], aim[seen], priority[seen]
    reached[fi] = UNSAFE
    keep = _best_per_group(fi, SAFETY_TRIALS * per_facet, priority)
    fi, pos, aim, priority = fi[keep], pos[keep], aim[keep], priority[keep]
    ok = safety.points_ok(pos)
    fi, pos, aim, priority = fi[ok], pos[ok], aim[ok], priority[ok]
    if reachable is not None and len(fi):
        reached[fi] = CUT_OFF
        ok = reachable(pos)
        fi, pos, aim, priority = fi[ok], pos[ok], aim[ok], priority[ok]
    keep = _best_per_group(fi, per_facet, priority)
    fi, pos, aim = fi[keep], pos[keep], aim[keep]
    reached[fi] = IN_SIGHT
    n = len(fi)
    return Viewpoints(pos, aim, centre[fi], np.full(n, -1), np.zeros(n), np.zeros(n, int)), reached


SURVEY_MAX_FACETS = 200    # unseen facets a sight survey searches; more are sampled and the counts scaled
                           # (a sample keeps the survey's cost bounded on meshes with many unseen facets)
SURVEY_BATCH = 128         # facets per search call: the rays of one call stay a moderate batch
SURVEY_TRIALS = 8          # candidates per facet that get the exact clearance test before a facet counts as UNSAFE
SURVEY_LEVELS = 2          # searches per facet, the second DENSER times the first (it finds many more in sight)


def sight_survey(unseen: np.ndarray, vis: VisibilityModel, safety: SafetyModel, view_distance: float,
                 seed: int = 2, reachable=None) -> dict:
    """Why the facets a plan leaves unseen are unseen: each one's sight search (SIGHT_DIRECTIONS, then
    DENSER times as many for those not found in sight), classified by how far it got. All of them are searched,
    or a random sample of SURVEY_MAX_FACETS whose counts are scaled to all. `in_sight` facets can be
    seen from some safe position (that `reachable`, when given, joins to the route); the others are, to
    this search's resolution, out of reach (a denser search finds a few more in sight: it is an
    estimate, not a bound). `cut_off`, present when some are, counts those seen only from safe
    positions no route reaches."""
    unseen = np.asarray(unseen, dtype=np.int64)
    rng = np.random.default_rng(seed)
    searched = unseen if len(unseen) <= SURVEY_MAX_FACETS else np.sort(rng.choice(unseen, SURVEY_MAX_FACETS, replace=False))
    reached = np.full(len(searched), NO_ROOM, np.int8)
    todo = np.arange(len(searched))
    for level in range(SURVEY_LEVELS):
        n_directions = SIGHT_DIRECTIONS * DENSER ** level
        batch = max(1, SURVEY_BATCH // DENSER ** level)
        for s in range(0, len(todo), batch):
            part = todo[s:s + batch]
            _, got = sight_search(searched[part], vis, safety, view_distance, rng, n_directions, SURVEY_TRIALS,
                                  reachable)
            reached[part] = np.maximum(reached[part], got)
        todo = todo[reached[todo] != IN_SIGHT]
    counts = np.bincount(reached, minlength=IN_SIGHT + 1) * (len(unseen) / max(1, len(searched)))
    out = {"unseen": int(len(unseen)), "searched": int(len(searched)), "no_room": int(round(counts[NO_ROOM])),
           "out_of_view": int(round(counts[OUT_OF_VIEW])), "hidden": int(round(counts[HIDDEN])),
           "unsafe": int(round(counts[UNSAFE])),
           "in_sight": int(round(counts[IN_SIGHT]))}
    if counts[CUT_OFF]:
        out["cut_off"] = int(round(counts[CUT_OFF]))
    return out


def survey_message(survey: dict, params: PlanParams, coverage: float, n_inspectable: int) -> str:
    """The sight survey in words: where the unseen facets are and what would reach them."""
    est = "about " if survey["searched"] < survey["unseen"] else ""
    parts = []
    if survey["no_room"]:
        parts.append(f"{est}{survey['no_room']} lie in recesses too narrow for safe_distance: every line of sight out "
                     f"of them meets the structure within about {2.25 * params.safe_distance:g} m (only a smaller "
                     "safe_distance could reach into them)")
    if survey["out_of_view"] and params.camera is not None:
        gsd = "any GSD" if params.gsd_mm is None else f"a GSD of at most {params.gsd_mm:g} mm/px"
        parts.append(f"{est}{survey['out_of_view']} are never whole in one photo within max_range "
                     f"({params.effective_max_range:g} m) at {gsd}, at most {params.max_incidence_deg:g} degrees from "
                     f"their normal and with the gimbal pitched {params.gimbal_pitch_min_deg:g} to "
                     f"{params.gimbal_pitch_max_deg:g} degrees, from an open position (facets larger than a photo's "
                     "footprint, or facing down beyond the gimbal's reach: a subdivided mesh, a coarser gsd_mm or a "
                     "wider gimbal range reaches them)")
    elif survey["out_of_view"]:
        parts.append(f"{est}{survey['out_of_view']} never have all three corners within max_range "
                     f"({params.effective_max_range:g} m) and the {params.fov_deg:g} degree view from an open position "
                     "(long thin facets: a subdivided mesh, a wider fov_deg or a longer max_range reaches them)")
    if survey["hidden"]:
        parts.append(f"{est}{survey['hidden']} have a corner hidden from every open position that has them in view "
                     "(behind or inside another part)")
    if survey["unsafe"]:
        parts.append(f"{est}{survey['unsafe']} are seen only from positions closer than safe_distance to another "
                     "part or below the lowest flyable altitude")
    if survey.get("cut_off"):
        parts.append(f"{est}{survey['cut_off']} are in sight only of safe positions the detour search does not join to "
                     "the route (a hollow or pocket whose openings, if any, are narrower than its grid passes, e.g. "
                     "between legs under an altitude ceiling): not reached by this plan")
    if survey["in_sight"]:
        parts.append(f"{est}{survey['in_sight']} are in sight of a safe position, left because each such viewpoint "
                     "would add little")
    ceiling = min(1.0, coverage + survey["in_sight"] / max(1, n_inspectable))
    verdict = (f"; about {ceiling:.3f} of the inspectable facets are in sight of a safe position at these "
               f"parameters (a denser search finds a little more), so the target {params.coverage_target:g} is out of reach"
               if ceiling < params.coverage_target else "")
    searched = (f"A sight search from {survey['searched']} of them at random, scaled to all" if est
                else "A sight search from each")
    return f"{searched}: " + "; ".join(parts) + verdict


def _best_per_group(group: np.ndarray, most: int, priority: np.ndarray) -> np.ndarray:
    """Indices of the at most `most` members of highest priority in each group."""
    if len(group) == 0:
        return np.zeros(0, int)
    srt = np.lexsort((-priority, group))
    g_sorted = group[srt]
    rank = np.arange(len(g_sorted)) - np.searchsorted(g_sorted, g_sorted, side="left")
    return np.sort(srt[rank < most])


class _Covered:
    """The paper's tally: a facet is covered once any photo sees it (`covered` updated in place)."""

    def __init__(self, covered: np.ndarray):
        self.covered = covered

    def gain(self, position, facets) -> int:
        return int((~self.covered[facets]).sum())

    def add(self, position, facets) -> None:
        self.covered[facets] = True


def fill_gaps(covered, eligible: np.ndarray, target: float, vis: VisibilityModel, safety: SafetyModel,
              view_distance: float, deadline: float, seed: int = 0,
              reachable=None) -> tuple[Viewpoints, list[np.ndarray], int]:
    """Greedy gap filling until the covered share of the `eligible` facets reaches `target`.
    `covered` is a bool per facet (the paper's: seen once), updated in place, or a camera.ViewTally
    (covered with `min_views` separate views), updated as photos are added; `reachable` (points ->
    bool), when given, keeps only candidates the route can reach. Returns the added viewpoints, their
    facet lists and how many rounds ran."""
    rng = np.random.default_rng(seed)
    n_eligible = max(1, int(eligible.sum()))
    tally = covered if hasattr(covered, "gain") else _Covered(covered)

    def share():
        return (tally.covered & eligible).sum() / n_eligible

    added, added_seen = [], []
    rounds = 0
    stale = 0
    # how often each facet was searched for a line of sight: a facet still unseen is searched again
    # only once every unseen facet has had as many searches, and then more densely
    searches = np.zeros(len(eligible), np.int8)
    level = 0
    # a round adding fewer than this many facets is unproductive; four in a row end the filling
    min_gain = max(1, int(MIN_ROUND_GAIN * n_eligible))
    # a viewpoint that adds fewer facets than this is not worth its flight
    min_pick = max(1, int(MIN_VIEWPOINT_GAIN * n_eligible))
    while share() < target and time.perf_counter() < deadline and stale < 4 and rounds < MAX_ROUNDS:
        covered = tally.covered
        uncovered = np.nonzero(~covered & eligible)[0]
        fresh = uncovered[searches[uncovered] <= level]
        # the rim of the unseen patches first (facets touching a seen one): the likeliest to be in some
        # line of sight, where facets deep in a recess mostly are not
        seen_vertex = np.zeros(len(vis.vertices), bool)
        seen_vertex[vis.faces[covered]] = True
        rim = fresh[seen_vertex[vis.faces[fresh]].any(axis=1)]
        if len(rim):
            fresh = rim
        if len(fresh) == 0:
            level += 1
            if level >= MAX_SEARCHES:
                break
            continue
        rounds += 1
        n_directions = SIGHT_DIRECTIONS * DENSER ** level
        # denser searches aim at fewer facets: every round casts about the same number of rays
        batch = max(1, BATCH_FACETS // DENSER ** level)
        pick = fresh if len(fresh) <= batch else rng.choice(fresh, batch, replace=False)
        searches[pick] += 1
        before = int((covered & eligible).sum())
        cand, _ = sight_search(pick, vis, safety, view_distance, rng, n_directions)
        if reachable is not None and len(cand):
            cand = cand.take(np.nonzero(reachable(cand.position))[0])
        if len(cand) == 0:
            stale += 1
            continue
        # score the candidates by the uncovered facets they see (rays to those facets' vertices only),
        # then measure in full only the ones taken
        seen = vis.visible_facets(cand.position, cand.direction, among=uncovered)

        def gain():
            return np.array([tally.gain(p, s) for p, s in zip(cand.position, seen)])

        gains = gain()
        picked_any = False
        # lazy greedy within the batch: take the best, discount the rest, repeat
        while gains.size and gains.max() >= min_pick and share() < target:
            j = int(np.argmax(gains))
            full = vis.visible_facets(cand.position[j], cand.direction[j])[0]
            added.append(cand.take([j]))
            added_seen.append(full)
            tally.add(cand.position[j], full)
            picked_any = True
            gains = gain()
            if time.perf_counter() >= deadline:
                break
        stale = 0 if picked_any and int((tally.covered & eligible).sum()) - before >= min_gain else stale + 1
    return Viewpoints.concat(added), added_seen, rounds

"""The route's stops: viewpoints and bare waypoints in flying order."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Stop:
    """One point of the route: a viewpoint (vp index) or a bare waypoint (connection, detour)."""

    vp: int | None
    point: np.ndarray


def cheapest_insertion(stops: list[Stop], point: np.ndarray) -> int:
    """Index at which inserting `point` lengthens the path least."""
    return insertion_index(np.array([s.point for s in stops]).reshape(-1, 3), point)


def insertion_index(pts: np.ndarray, point: np.ndarray) -> int:
    """cheapest_insertion on the stops' points (n, 3): for callers that insert many points and keep the
    array, not a list of stops to convert each time."""
    if len(pts) < 2:
        return len(pts)
    a, b = pts[:-1], pts[1:]
    extra = np.linalg.norm(a - point, axis=1) + np.linalg.norm(b - point, axis=1) - np.linalg.norm(b - a, axis=1)
    j = int(np.argmin(extra))
    # appending at either end may be cheaper than any interior edge
    end_costs = [np.linalg.norm(pts[0] - point), np.linalg.norm(pts[-1] - point)]
    if min(end_costs) < extra[j]:
        return 0 if end_costs[0] <= end_costs[1] else len(pts)
    return j + 1


def insertion_order(stops: list[Stop]) -> list[Stop]:
    """The stops reordered by cheapest insertion, taken in their given order (the path's ends may
    change): where most of a spiral's stops are gone, its order zigzags between what is left."""
    out: list[Stop] = []
    for s in stops:
        out.insert(cheapest_insertion(out, s.point), s)
    return out

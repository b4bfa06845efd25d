"""Certification: every segment of the route keeps the safe distance, by a detour where the straight
segment does not; a viewpoint that cannot be reached safely is dropped and reported, never flown."""

from __future__ import annotations

import numpy as np

from ..safety import SafetyModel
from .detours import DetourPlanner
from .stops import Stop

TRAPPED_AFTER = 3   # stops in a row unreachable from one stop: that stop is the one cut off


def finalize(stops: list[Stop], safety: SafetyModel, detours: DetourPlanner) -> tuple[list[Stop], list[int], int]:
    """Certify every segment; detour the unsafe ones; drop viewpoints that cannot be reached.
    Returns (stops with detour points, dropped viewpoints, detours inserted)."""
    # bare waypoints (connection points) that are themselves unsafe cannot be flown
    stops = [s for s in stops if s.vp is not None or safety.points_ok(s.point[None])[0]]
    if len(stops) < 2:
        return stops, [], 0
    pts = np.array([s.point for s in stops])
    ok = safety.segments_clear(pts[:-1], pts[1:])
    if ok.all():
        return stops, [], 0
    out = [stops[0]]
    n_detours = 0
    i = 1
    failed: list[int] = []   # stops found unreachable from out[-1], in a row
    while i < len(stops):
        nxt = stops[i]
        prev = out[-1]
        straight_ok = ok[i - 1] if prev is stops[i - 1] else safety.segments_clear(prev.point[None], nxt.point[None])[0]
        if straight_ok:
            out.append(nxt)
            failed = []
            i += 1
            continue
        way = detours.find(prev.point, nxt.point)
        if way is not None:
            out += [Stop(None, p) for p in way]
            out.append(nxt)
            n_detours += 1
            failed = []
            i += 1
            continue
        failed.append(i)
        if len(failed) >= TRAPPED_AFTER and prev.vp is not None and _stands_cut_off(prev, [stops[j] for j in failed], detours):
            # nothing after it is reachable: the stop we stand on is cut off (a pocket between legs,
            # under a tank), not the ones after it. Drop it instead and go on from before it; as the
            # first stop, the next one takes its place.
            out.pop()
            i = failed[0]
            failed = []
            if not out:
                out.append(stops[i])
                i += 1
            continue
        i += 1
    # every viewpoint not flown is dropped (a stop dropped as cut off may have been retried and kept)
    kept = {id(st) for st in out}
    dropped = [st.vp for st in stops if st.vp is not None and id(st) not in kept]
    return out, dropped, n_detours


def _stands_cut_off(prev: Stop, failed: list[Stop], detours: DetourPlanner) -> bool:
    """Whether the stop stood on, not the ones that failed from it, is the one cut off: not so when it
    is in the open air and none of them is (they are in a closed hollow or a pocket, e.g. a cooling
    tower's inside under an altitude ceiling: dropping the open-air stop instead would drop the next
    open-air stops one after another)."""
    if not detours.in_open_air(prev.point):
        return True
    return any(detours.in_open_air(s.point) for s in failed)

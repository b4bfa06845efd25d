"""Missions that fit the aircraft: the flown path split into sorties that each start and end at the take-off point.

A sortie is: take-off point -> straight climb to the launch point above it -> collision-free transit to
path[start] -> path[start:stop] -> collision-free transit back to the launch point -> descent to the
take-off point. The climb and descent are the take-off and landing of the crew's chosen spot; every
other leg comes from the pipeline's `connect(a, b)`, which returns a collision-free polyline (m, 3) from
a to b (endpoints included or not, both are accepted) or None when there is none.

Each sortie keeps within
  - max_waypoints_per_mission (default 99, the Litchi / DJI Fly limit): waypoints in its file, i.e. the
    launch point, the transit points and its path points;
  - the battery: length / speed_mps + hover_s per photo <= max_flight_time_s * (1 - reserve).
Sorties are cut greedily (each takes as much of the path as fits), with the straight-line distance home
as a lower bound so `connect` is called about twice per sortie.

JSON shape of one sortie (the plan document's "sorties" list), metres and seconds, mesh frame:
  {"index": 0, "path_range": [start, stop],           # path[start:stop], stop exclusive
   "waypoints": 42, "photos": 30, "length_m": 812.4, "flight_time_s": 222.5,
   "transit_in": [[x, y, z], ...],                      # take-off point, launch point, ..., path[start]
   "transit_out": [[x, y, z], ...]}                     # path[stop - 1], ..., launch point, take-off point
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import PlanningFailed
from .georef import default_takeoff
from .params import PlanParams

DEFAULT_MAX_WAYPOINTS = 99           # Litchi and DJI Fly missions
MIN_LAUNCH_CLIMB_M = 5.0             # the launch point is at least this far above the take-off point

Connect = Callable[[np.ndarray, np.ndarray], "np.ndarray | None"]


@dataclass
class Sortie:
    index: int
    path_start: int
    path_stop: int                   # exclusive
    transit_in: np.ndarray           # (m, 3) take-off point ... path[path_start]
    transit_out: np.ndarray          # (m, 3) path[path_stop - 1] ... take-off point
    waypoints: int
    photos: int
    length_m: float
    flight_time_s: float

    def to_json(self) -> dict:
        r = lambda a: np.round(np.asarray(a, dtype=np.float64), 6).tolist()  # noqa: E731
        return {"index": self.index, "path_range": [self.path_start, self.path_stop], "waypoints": self.waypoints,
                "photos": self.photos, "length_m": round(self.length_m, 3), "flight_time_s": round(self.flight_time_s, 1),
                "transit_in": r(self.transit_in), "transit_out": r(self.transit_out)}


def flight_time_s(length_m: float, photos: int, params: PlanParams) -> float:
    """Estimated flight time: cruise at speed_mps plus hover_s at each photo."""
    return float(length_m) / params.speed_mps + photos * params.hover_s


def battery_budget_s(params: PlanParams) -> float:
    return params.max_flight_time_s * (1.0 - params.reserve)


def launch_point(takeoff: np.ndarray, params: PlanParams) -> np.ndarray:
    """Where the sortie's certified flight begins: straight above the take-off point, clear of the ground."""
    return np.asarray(takeoff, dtype=np.float64) + [0.0, 0.0, max(2.0 * params.safe_distance, MIN_LAUNCH_CLIMB_M)]


def _polyline_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _transit(connect: Connect, a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    way = connect(a, b)
    if way is None:
        return None
    way = np.asarray(way, dtype=np.float64).reshape(-1, 3)
    if len(way) == 0 or not np.allclose(way[0], a):
        way = np.vstack([a, way])
    if not np.allclose(way[-1], b):
        way = np.vstack([way, b])
    return way


def split_sorties(path, path_viewpoints, params: PlanParams, connect: Connect, *,
                  takeoff=None, ground_z: float | None = None, ceiling=None) -> list[Sortie]:
    """Split the flown path into sorties (see the module doc). `takeoff` (mesh frame, metres) overrides
    params.takeoff; without either the take-off point is below path[0] at `ground_z` (else params.ground_z).
    `ceiling` (airspace.Ceiling): the launch climb must stay under it, and every transit is checked
    against it once more (`connect` certifies them under it already when the safety model has it).

    Raises PlanningFailed (`sortie_too_long` or `no_transit`, details naming the path point, the limit
    and how many sorties were flyable before it) when a path point cannot be flown within the budget
    even alone, or when no collision-free transit to or from the launch point exists.
    """
    path = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    n = len(path)
    if n == 0:
        return []
    if takeoff is None:
        takeoff = params.takeoff
    if takeoff is None:
        gz = ground_z if ground_z is not None else params.ground_z
        if gz is None:
            raise ValueError("split_sorties needs a take-off point: params.takeoff, takeoff= or ground_z=")
        takeoff = default_takeoff(path, gz)
    takeoff = np.asarray(takeoff, dtype=np.float64)
    launch = launch_point(takeoff, params)
    climb = float(np.linalg.norm(launch - takeoff))
    if ceiling is not None and not ceiling.points_under(launch[None])[0]:
        raise PlanningFailed(f"the launch point {climb:g} m above the take-off point is over the altitude ceiling "
                             f"({ceiling.max_altitude_m:g} m): raise max_altitude_m", code="ceiling_too_low")
    budget = battery_budget_s(params)
    limit = params.max_waypoints_per_mission or DEFAULT_MAX_WAYPOINTS
    is_photo = np.array([v is not None for v in path_viewpoints], dtype=bool)
    step = np.r_[0.0, np.linalg.norm(np.diff(path, axis=0), axis=1)]

    sorties: list[Sortie] = []
    i = 0
    while i < n:
        tin = _transit(connect, launch, path[i])
        if tin is None:
            raise PlanningFailed(f"no collision-free transit from the take-off point to path point {i}",
                                 code="no_transit", details={"path_point": i, "flyable_sorties": len(sorties)})
        transit_in = np.vstack([takeoff, tin])
        in_len = climb + _polyline_length(tin)
        in_wps = len(tin) - 1                      # the launch point and the transit points before path[i]
        # farthest end k (inclusive) that the lower bounds allow: straight home, launch point as the only return waypoint
        lengths, photos, k = [], [], i
        acc, ph = in_len, 0
        while k < n:
            acc += step[k] if k > i else 0.0
            ph += int(is_photo[k])
            home_lb = float(np.linalg.norm(path[k] - launch)) + climb
            if in_wps + (k - i + 1) + 1 > limit or flight_time_s(acc + home_lb, ph, params) > budget:
                break
            lengths.append(acc)
            photos.append(ph)
            k += 1
        chosen = None
        for end in range(i + len(lengths) - 1, i - 1, -1):
            tout = _transit(connect, path[end], launch)
            if tout is None:
                continue
            total = lengths[end - i] + _polyline_length(tout) + climb
            count = in_wps + (end - i + 1) + (len(tout) - 1)
            t = flight_time_s(total, photos[end - i], params)
            if count <= limit and t <= budget:
                chosen = (end, np.vstack([tout, takeoff]), count, total, t, photos[end - i])
                break
        if chosen is None:
            raise _too_long(i, len(sorties), path[i], launch, climb, in_len, in_wps, int(is_photo[i]), limit, params)
        end, transit_out, count, total, t, ph = chosen
        sorties.append(Sortie(len(sorties), i, end + 1, transit_in, transit_out, count, ph, total, t))
        i = end + 1
    if ceiling is not None:
        _check_transits_under(sorties, ceiling)
    return sorties


def _check_transits_under(sorties: list[Sortie], ceiling) -> None:
    """Every transit leg under the ceiling (the climb and descent are vertical under the launch point)."""
    for s in sorties:
        for way in (s.transit_in[1:], s.transit_out[:-1]):
            if len(way) > 1 and not ceiling.segments_under(way[:-1], way[1:]).all():
                raise PlanningFailed(f"a transit of sortie {s.index} would climb over the altitude ceiling",
                                     code="transit_over_ceiling")
def _too_long(i: int, flyable: int, point, launch, climb: float, in_len: float, in_wps: int, photo: int,
              limit: int, params: PlanParams) -> PlanningFailed:
    """Why path point i fits no sortie even alone: the waypoint limit (launch point, the point, launch
    point again) or the battery (there and straight back, at the least)."""
    least_waypoints = in_wps + 2
    least_s = flight_time_s(in_len + float(np.linalg.norm(np.asarray(point) - launch)) + climb, photo, params)
    budget = battery_budget_s(params)
    if least_waypoints > limit:
        limit_name = "max_waypoints_per_mission"
        fix = f"a sortie needs at least {least_waypoints} waypoints: raise max_waypoints_per_mission ({limit})"
    elif least_s > budget:
        limit_name = "max_flight_time_s"
        fix = (f"flying there and back takes at least {least_s:.0f} s, over one battery ({params.max_flight_time_s:g} s "
               f"less {params.reserve:.0%} reserve = {budget:.0f} s at {params.speed_mps:g} m/s): move the take-off "
               "point closer or raise max_flight_time_s")
    else:
        limit_name = "transit_home"
        fix = ("no collision-free way back to the take-off point fits the battery and the waypoint limit: move the "
               "take-off point or raise max_flight_time_s")
    return PlanningFailed(f"path point {i} cannot be flown from the take-off point within one sortie: {fix}",
                          code="sortie_too_long",
                          details={"path_point": i, "flyable_sorties": flyable, "limit": limit_name,
                                   "least_waypoints": least_waypoints, "max_waypoints_per_mission": limit,
                                   "least_flight_time_s": round(least_s, 1), "battery_budget_s": round(budget, 1)})


def sorties_json(sorties: list[Sortie]) -> list[dict]:
    return [s.to_json() for s in sorties]


def sorties_stats(sorties: list[Sortie]) -> dict:
    """For the plan's stats: how many sorties and the estimated flight time of each and in total, seconds."""
    return {"sorties": len(sorties),
            "sortie_flight_time_s": [round(s.flight_time_s, 1) for s in sorties],
            "flight_time_s": round(sum(s.flight_time_s for s in sorties), 1)}


def clear_takeoff(first_point: np.ndarray, ground_z: float, safety, params: PlanParams,
                  bounds: np.ndarray, joined=None) -> np.ndarray:
    """The default take-off point: on the ground below the first waypoint, or, where that is under or
    beside the structure (`bounds`, a first viewpoint above a roof), the nearest place straight out from
    the structure's centre whose launch point is safe and whose climb to it meets no occupied voxel.
    `joined` (points -> bools), when given, must also accept the launch point (free space that joins it
    to the route)."""
    first = np.asarray(first_point, dtype=np.float64)
    lo, hi = np.asarray(bounds, dtype=np.float64)[:, :2]
    reach_m = float(np.linalg.norm(hi - lo)) + params.view_distance
    out = first[:2] - (lo + hi) / 2.0
    n = float(np.linalg.norm(out))
    out = out / n if n > 1e-9 else np.array([1.0, 0.0])
    step = max(safety.safe_distance, 0.5)
    for k in range(int(np.ceil(reach_m / step)) + 1):
        xy = first[:2] + out * k * step
        takeoff = np.array([xy[0], xy[1], float(ground_z)])
        launch = launch_point(takeoff, params)
        column = takeoff + (launch - takeoff) * np.linspace(0.0, 1.0, 16)[:, None]
        if safety.points_ok(launch[None])[0] and not safety.occupied(column).any() and \
                (joined is None or joined(launch[None])[0]):
            return takeoff
    return default_takeoff(first[None], ground_z)


def make_connect(safety, detours) -> Connect:
    """The pipeline's `connect`: the straight segment when the SafetyModel certifies it, else a DetourPlanner
    polyline (whose segments it certified too), else None. The same checks as the flown path."""

    def connect(a, b):
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        if not safety.points_ok(np.vstack([a, b])).all():
            return None
        if safety.segments_clear(a[None], b[None])[0]:
            return np.vstack([a, b])
        way = detours.find(a, b)
        return None if way is None else np.vstack([a, np.asarray(way).reshape(-1, 3), b])

    return connect

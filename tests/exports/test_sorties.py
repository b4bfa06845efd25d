"""Splitting the path into sorties: the arithmetic, with a straight-line `connect` stub (no obstacles).

The stub stands in for the pipeline's collision-free connector only to check the waypoint and battery
bookkeeping; the pipeline's own connector is exercised in test_pipeline_exports. Expected figures come
from the definitions (README, planner_core.sorties' docstring), worked out here, never from the module.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest

from planner_core.errors import PlanningFailed
from planner_core.exports import render_exports
from planner_core.georef import waypoint_table
from planner_core.params import PlanParams
from planner_core.sorties import sorties_json, sorties_stats, split_sorties

from .conftest import ORIGINS, make_doc


def straight_line_connect_stub(a, b):
    """Test stub: the straight segment a -> b, as if nothing were in the way."""
    return np.array([a, b])


def dogleg_connect_stub(a, b):
    """Test stub: a -> (a.x, a.y, max z + 10) -> (b.x, b.y, same) -> b, two transit points per leg."""
    top = max(a[2], b[2]) + 10.0
    return np.array([a, [a[0], a[1], top], [b[0], b[1], top], b])


# the launch point: straight above the take-off point by the larger of 5 m and twice safe_distance
# (2 m by default), so 5 m in every test here
LAUNCH_CLIMB_M = 5.0
MAX_WAYPOINTS = 99                  # the default limit (Litchi and DJI Fly missions)
DEFAULT_BUDGET_S = 1200.0 * 0.75    # default max_flight_time_s less the default 25 % reserve


def _launch(takeoff):
    return np.asarray(takeoff, dtype=float) + [0.0, 0.0, LAUNCH_CLIMB_M]


def _line(n, spacing=10.0, z=20.0):
    path = np.array([[spacing * k, 0.0, z] for k in range(n)])
    return path, [k if k % 2 == 0 else None for k in range(n)]


def _polyline_len(p):
    return float(np.linalg.norm(np.diff(np.asarray(p), axis=0), axis=1).sum())


def check_sorties(sorties, path, vps, params, takeoff, budget_s=DEFAULT_BUDGET_S, limit=MAX_WAYPOINTS):
    """Each sortie against the definition; returns each one's flight time worked out here."""
    n = len(path)
    assert sorties[0].path_start == 0 and sorties[-1].path_stop == n
    for a, b in zip(sorties, sorties[1:]):
        assert a.path_stop == b.path_start                     # a partition of the path, in order
    times = []
    for s in sorties:
        np.testing.assert_allclose(s.transit_in[0], takeoff)
        np.testing.assert_allclose(s.transit_out[-1], takeoff)
        np.testing.assert_allclose(s.transit_in[1], _launch(takeoff))
        np.testing.assert_allclose(s.transit_out[-2], _launch(takeoff))
        np.testing.assert_allclose(s.transit_in[-1], path[s.path_start])
        np.testing.assert_allclose(s.transit_out[0], path[s.path_stop - 1])
        flown = np.vstack([s.transit_in, path[s.path_start + 1:s.path_stop], s.transit_out[1:]])
        assert s.length_m == pytest.approx(_polyline_len(flown))
        photos = sum(v is not None for v in vps[s.path_start:s.path_stop])
        assert s.photos == photos
        times.append(_polyline_len(flown) / params.speed_mps + photos * params.hover_s)
        assert s.flight_time_s == pytest.approx(times[-1])
        assert times[-1] <= budget_s + 1e-9
        # waypoints in the file: everything but the take-off point at both ends
        assert s.waypoints == len(flown) - 2 <= limit
    return times


def test_one_sortie_when_everything_fits():
    path, vps = _line(10)
    params = PlanParams()
    takeoff = np.array([0.0, 0.0, 0.0])
    sorties = split_sorties(path, vps, params, straight_line_connect_stub, ground_z=0.0)
    assert len(sorties) == 1
    check_sorties(sorties, path, vps, params, takeoff)
    # take-off 0 -> launch 5 m -> 15 m up to path[0] -> 90 m along -> back along the diagonal -> down 5 m
    assert sorties[0].length_m == pytest.approx(5 + 15 + 90 + np.hypot(90, 15) + 5)


def test_waypoint_limit_splits_exactly():
    path, vps = _line(10)
    params = PlanParams(max_waypoints_per_mission=6)
    sorties = split_sorties(path, vps, params, straight_line_connect_stub, ground_z=0.0)
    # launch point + 4 path points + launch point = 6 waypoints
    assert [(s.path_start, s.path_stop) for s in sorties] == [(0, 4), (4, 8), (8, 10)]
    assert [s.waypoints for s in sorties] == [6, 6, 4]
    check_sorties(sorties, path, vps, params, np.array([0.0, 0.0, 0.0]), limit=6)


def test_transit_points_count_against_the_limit():
    path, vps = _line(10)
    params = PlanParams(max_waypoints_per_mission=8)
    sorties = split_sorties(path, vps, params, dogleg_connect_stub, ground_z=0.0)
    # launch + 2 transit points in, 2 transit points + launch out: 6, so 2 path points per sortie
    assert all(s.waypoints <= 8 for s in sorties)
    assert [s.path_stop - s.path_start for s in sorties] == [2] * 5
    check_sorties(sorties, path, vps, params, np.array([0.0, 0.0, 0.0]), limit=8)


def test_battery_budget_splits_and_is_respected():
    path, vps = _line(40)                       # 390 m of path, 20 photos
    params = PlanParams(speed_mps=5.0, hover_s=3.0, max_flight_time_s=200.0, reserve=0.25)
    budget_s = 150.0                            # 200 s less the 25 % reserve
    takeoff = np.array([195.0, -30.0, 0.0])
    sorties = split_sorties(path, vps, params, straight_line_connect_stub, takeoff=takeoff)
    assert len(sorties) >= 2
    times = check_sorties(sorties, path, vps, params, takeoff, budget_s=budget_s)
    # greedy: one more path point would have broken the budget (checked with the straight return)
    for s in sorties[:-1]:
        j = s.path_stop
        flown = np.vstack([s.transit_in, path[s.path_start + 1:j + 1], path[j], _launch(takeoff), takeoff])
        photos = s.photos + (vps[j] is not None)
        assert _polyline_len(flown) / 5.0 + photos * 3.0 > budget_s
    stats = sorties_stats(sorties)
    assert stats["sorties"] == len(sorties)
    assert stats["sortie_flight_time_s"] == pytest.approx(times, abs=0.05)
    assert stats["flight_time_s"] == pytest.approx(sum(times), abs=0.05)


def test_a_point_out_of_battery_range_fails_clearly():
    path = np.array([[5000.0, 0.0, 20.0]])
    with pytest.raises(PlanningFailed) as e:
        split_sorties(path, [0], PlanParams(max_flight_time_s=60.0), straight_line_connect_stub, takeoff=[0.0, 0.0, 0.0])
    assert e.value.code == "sortie_too_long" and "max_flight_time_s" in e.value.message


def test_no_transit_fails_clearly():
    path, vps = _line(3)
    with pytest.raises(PlanningFailed) as e:
        split_sorties(path, vps, PlanParams(), lambda a, b: None, ground_z=0.0)
    assert e.value.code == "no_transit"


def test_takeoff_needs_a_ground():
    path, vps = _line(3)
    with pytest.raises(ValueError):
        split_sorties(path, vps, PlanParams(), straight_line_connect_stub)


def test_sortie_json_feeds_the_exporters():
    """The hand-made plan (6 path points, photos at 0, 2, 4, 5) in missions of at most 4 waypoints, with
    straight transits: launch point, two path points, launch point in each, so path[0:2], [2:4], [4:6],
    with one, one and two photos; the take-off point is below the first waypoint, on the ground."""
    doc = make_doc(ORIGINS["egm96"])
    params = PlanParams(max_waypoints_per_mission=4, ground_z=0.0)
    sorties = split_sorties(doc["path"], doc["path_viewpoints"], params, straight_line_connect_stub, ground_z=0.0)
    assert [(s.path_start, s.path_stop) for s in sorties] == [(0, 2), (2, 4), (4, 6)]
    check_sorties(sorties, np.asarray(doc["path"]), doc["path_viewpoints"], params, [20.0, 0.0, 0.0], limit=4)
    doc["sorties"] = sorties_json(sorties)
    one = doc["sorties"][0]
    assert set(one) == {"index", "path_range", "waypoints", "photos", "length_m", "flight_time_s", "transit_in", "transit_out"}
    assert [(s["path_range"], s["waypoints"], s["photos"]) for s in doc["sorties"]] == \
        [([0, 2], 4, 1), ([2, 4], 4, 1), ([4, 6], 4, 2)]
    table = waypoint_table(doc)
    assert [m.count for m in table.missions] == [4, 4, 4]
    assert sum(a == "photo" for a in table.action) == 4
    z = zipfile.ZipFile(io.BytesIO(render_exports(doc, ["litchi"])["litchi"].content))
    assert len([n for n in z.namelist() if n.endswith(".csv")]) == 3


class _OpenSky:
    """Safety of empty space: every point safe, nothing occupied."""

    def __init__(self, safe_distance: float = 2.0):
        self.safe_distance = safe_distance

    def points_ok(self, points):
        return np.ones(len(points), bool)

    def occupied(self, points):
        return np.zeros(len(points), bool)


def test_default_takeoff_leaves_a_pocket_the_route_does_not_join():
    # the first waypoint above a closed hollow (here: within 10 m of the origin in plan): below it is the
    # hollow's floor; the take-off must be the nearest point straight out that is outside it
    from planner_core.sorties import clear_takeoff

    params, bounds = PlanParams(), np.array([[-30.0, -30.0, 0.0], [30.0, 30.0, 100.0]])
    first = np.array([5.0, 0.0, 80.0])
    below = clear_takeoff(first, 0.0, _OpenSky(), params, bounds)
    assert np.allclose(below, [5.0, 0.0, 0.0])
    outside = clear_takeoff(first, 0.0, _OpenSky(), params, bounds,
                            joined=lambda pts: np.hypot(pts[:, 0], pts[:, 1]) > 10.0)
    assert outside[2] == 0.0 and outside[1] == 0.0 and 10.0 < outside[0] <= 10.0 + 2.0

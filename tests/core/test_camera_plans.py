"""Camera-grade plans (issue 15) on real meshes, checked by code that is not the planner's: the
coverage recounted by tests/core/camera_recount.py (its own projection, trimesh rays, its own 5-degree
search), clearance by python-fcl, the gimbal pitch of every photo from the plan document."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import planner_core
from planner_core import synthetic
from planner_core.camera import PRESETS
from tests.conftest import MESHES
from tests.core.camera_recount import recount_views
from tests.core.independent import FclClearance, check_plan_document, clearance_violation

CAMERA_GRADE = {"camera": "mavic3e_wide", "gsd_mm": 5.0, "max_incidence_deg": 60.0, "min_views": 3}
# meshes whose facets fit in one photo at 5 mm/px (the coarse ones are out of reach whatever is flown)
RECOUNTED = {"eth_bigben.stl": 1.0, "eth_hoa_hakanaia.stl": 1.0, "cgal_cactus.stl": 30.0}


def _pitch_deg(doc) -> np.ndarray:
    d = np.array([v["direction"] for v in doc["viewpoints"]], float)
    return np.degrees(np.arcsin(np.clip(d[:, 2], -1.0, 1.0)))


def _mesh(name: str, scale: float) -> trimesh.Trimesh:
    m = trimesh.load(MESHES / name, process=False)
    m = trimesh.Trimesh(np.asarray(m.vertices) * scale, m.faces, process=False)
    m.merge_vertices()
    return m


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RECOUNTED))
def test_camera_grade_coverage_is_recounted(meshes_dir, name):
    scale = RECOUNTED[name]
    params = dict(CAMERA_GRADE, scale=scale)
    doc = planner_core.plan(meshes_dir / name, params).to_json()
    mesh = _mesh(name, scale)
    check_plan_document(doc, mesh)
    stats, p = doc["stats"], doc["params"]
    assert p["camera"] == "mavic3e_wide" and p["max_range"] == pytest.approx(PRESETS["mavic3e_wide"].distance_for_gsd(5.0))
    views = recount_views(mesh, [v["position"] for v in doc["viewpoints"]], [v["direction"] for v in doc["viewpoints"]],
                          PRESETS["mavic3e_wide"].model_dump(), p["max_range"], 5.0, 60.0, cap=3)
    assert abs((views >= 3).mean() - stats["coverage"]) <= 0.01
    for k in ("1", "2", "3"):
        assert abs((views >= int(k)).mean() - stats["coverage_by_views"][k]) <= 0.01, k
    assert stats["coverage_inspectable"] >= 0.9
    assert 0 < stats["gsd_mm"]["median"] <= stats["gsd_mm"]["p95"] <= 5.0
    assert 0 <= stats["incidence_deg"]["median"] <= stats["incidence_deg"]["p95"] <= 60.0
    pitch = _pitch_deg(doc)
    assert pitch.min() >= -90.0 - 1e-6 and pitch.max() <= 30.0 + 1e-6
    path = np.asarray(doc["path"], float)
    why = clearance_violation(FclClearance(mesh), path, p["safe_distance"], p["ground_z"])
    assert why is None, why


@pytest.mark.slow
def test_gimbal_limits_move_or_drop_and_say_so():
    """A T-shaped tower's arms are seen from below by the spiral: with the gimbal held at or below
    level, those viewpoints are moved (or dropped), counted, and no photo is pitched up."""
    plan = planner_core.plan(synthetic.tower_two_arms(), dict(CAMERA_GRADE, min_views=1, gimbal_pitch_max_deg=0.0))
    doc = plan.to_json()
    s = doc["stats"]
    assert s["gimbal_moved"] + s["gimbal_dropped"] > 0
    assert any("gimbal pitch outside" in w for w in s["warnings"])
    assert _pitch_deg(doc).max() <= 1e-6
    assert plan.facet_gsd_mm is not None and len(plan.facet_gsd_mm) == s["facets"]
    covered = plan.facet_covered
    assert np.all(plan.facet_gsd_mm[covered] <= 5.0) and np.all(np.isinf(plan.facet_gsd_mm[~covered]))


@pytest.mark.slow
def test_gimbal_drops_under_a_ceiling_keep_the_books_aligned():
    """Viewpoints lowered under the ceiling and then dropped by the gimbal: the ceiling's book of lowered
    viewpoints follows the gimbal's drops (it crashed on fg_coolingtower and the wind turbine in the
    camera-grade peers case: shapes not broadcastable)."""
    mesh = synthetic.tower_two_arms()
    top = float(mesh.bounds[1][2] - mesh.bounds[0][2])
    plan = planner_core.plan(mesh, dict(CAMERA_GRADE, min_views=1, gimbal_pitch_max_deg=0.0,
                                        max_altitude_m=0.7 * top, altitude_rule="none"))
    s = plan.to_json()["stats"]
    assert s["gimbal_dropped"] > 0 and s["ceiling_lowered"] > 0
    assert s["highest_waypoint_m"] <= 0.7 * top + 1e-6
    assert _pitch_deg(plan.to_json()).max() <= 1e-6


@pytest.mark.slow
def test_paper_mode_documents_have_no_camera_members(meshes_dir):
    doc = planner_core.plan(meshes_dir / "eth_hoa_hakanaia.stl", {}).to_json()
    for key in ("camera", "gsd_mm", "min_views", "gimbal_pitch_max_deg"):
        assert key not in doc["params"]
    for key in ("coverage_by_views", "gsd_mm", "incidence_deg", "gimbal_moved"):
        assert key not in doc["stats"]


@pytest.mark.slow
def test_cooling_tower_outer_wall_is_flown_under_the_ceiling(meshes_dir):
    """The 131 m cooling tower camera-grade under the EU 120 m ceiling: its hollow is not joined to the
    route, and the certification once dropped every outer viewpoint after the first run of unreachable
    inner ones (each outer stop taken for the one cut off), covering 0.037 of the facets. Recounted with
    trimesh rays: the outer wall is photographed up to the ceiling, and the stats agree."""
    name = "fg_coolingtower.stl"
    doc = planner_core.plan(meshes_dir / name, CAMERA_GRADE).to_json()
    mesh = _mesh(name, 1.0)
    check_plan_document(doc, mesh)
    stats, p = doc["stats"], doc["params"]
    pos = np.array([v["position"] for v in doc["viewpoints"]], float)
    views = recount_views(mesh, pos, [v["direction"] for v in doc["viewpoints"]], PRESETS["mavic3e_wide"].model_dump(),
                          p["max_range"], 5.0, 60.0, cap=3)
    for k in ("1", "2", "3"):
        assert abs((views >= int(k)).mean() - stats["coverage_by_views"][k]) <= 0.01, k
    assert (views >= 1).mean() >= 0.25
    centroid_z = np.asarray(mesh.triangles_center)[:, 2]
    for lo in range(50, 120, 10):       # the outer wall, band by band up to the ceiling
        assert (views[(centroid_z >= lo) & (centroid_z < lo + 10)] >= 3).sum() >= 10, lo
    takeoff_z = float(np.asarray(doc["takeoff"], float)[2])
    assert pos[:, 2].max() - takeoff_z <= 120.0 + 1e-6
    # the facets left are said: in sight only from where the route does not reach, and lost to the ceiling
    assert stats["sight_survey"].get("cut_off", 0) > 0
    assert any("the detour search does not join to the route" in w for w in stats["warnings"])
    assert any(w.startswith("altitude ceiling 120 m") for w in stats["warnings"])
    dropped = next(w for w in stats["warnings"] if "could not be reached safely" in w)
    assert dropped.startswith(f"{stats['unreachable_dropped']} viewpoints") and "inspectable facets (" in dropped
    lost = int(dropped.split(": ")[1].split(" inspectable")[0])
    assert 0 < lost <= int((views < 3).sum())      # the facets the dropped would have seen are still short
    why = clearance_violation(FclClearance(mesh), np.asarray(doc["path"], float), p["safe_distance"], p["ground_z"])
    assert why is None, why


@pytest.mark.slow
def test_short_of_the_target_the_photos_that_add_no_view_leave_before_pruning(meshes_dir):
    """The osrf water tower camera-grade is short of the target (its tank's facets are larger than a
    photo at 5 mm/px): the set multi-cover still leaves out the photos that add no view (a route of
    every candidate is slow to prune on a big structure), the warning says why the target is out of
    reach, and an independent recount agrees with the stats."""
    name = "osrf_water_tower.stl"
    doc = planner_core.plan(meshes_dir / name, CAMERA_GRADE).to_json()
    mesh = _mesh(name, 1.0)
    check_plan_document(doc, mesh)
    stats, p = doc["stats"], doc["params"]
    assert stats["coverage_inspectable"] < p["coverage_target"]
    assert stats["preselection_dropped"] > 0
    assert any("is below the target" in w and "never whole in one photo" in w for w in stats["warnings"])
    views = recount_views(mesh, [v["position"] for v in doc["viewpoints"]], [v["direction"] for v in doc["viewpoints"]],
                          PRESETS["mavic3e_wide"].model_dump(), p["max_range"], 5.0, 60.0, cap=3)
    for k in ("1", "2", "3"):
        assert abs((views >= int(k)).mean() - stats["coverage_by_views"][k]) <= 0.01, k

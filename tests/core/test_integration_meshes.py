"""Every real mesh in ../shared/meshes and every synthetic structure is planned; each plan is checked
by code that is not the planner's: python-fcl clearance, a trimesh-ray recount of visible facets,
the path length summed again, altitudes against the ground."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import planner_core
from planner_core import synthetic
from tests.conftest import MESHES, shared_meshes
from tests.core.independent import FclClearance, check_plan_document, clearance_violation, recount_visible

SHARED_NAMES = [p.name for p in shared_meshes()] or ["<missing shared meshes>"]

# Per mesh: planning parameters and the least coverage of inspectable facets expected. TARGET means
# coverage_target (0.95) must be reached; a number is a measured floor where the planner falls short
# today (known shortfalls, stated in the issue notes): regressions below it fail.
TARGET = "target"
CASES = {
    "aco_model1.stl": ({}, TARGET),
    # a 5 m scale model of an elevated tank: the paper's parameters scaled by 0.3 to its size
    "bscout_elevated_tank.stl": ({"view_distance": 6.0, "safe_distance": 1.0, "curve_step": 0.6}, TARGET),
    "cgal_cactus.stl": ({"scale": 30.0}, TARGET),
    # armpits, between the legs: 0.932; the attainable ceiling under safe_distance 2 m is about 0.94
    # (bench/coverage_ceiling.py), below the target
    "cgal_man.stl": ({"scale": 30.0}, 0.93),
    "eth_bigben.stl": ({}, TARGET),
    "eth_hoa_hakanaia.stl": ({}, TARGET),
    "fg_coolingtower.stl": ({}, 0.65),                # open thick-walled shell: much of the inner wall is not reached
    "fg_water_tower.stl": ({}, TARGET),
    "npm_bunny.stl": ({"scale": 3.0}, TARGET),
    "osrf_water_tower.stl": ({}, 0.58),               # 53 overlapping bodies, thin braces
}
SYNTHETIC = {
    "tower": synthetic.tower,
    "tower_two_arms": synthetic.tower_two_arms,
    "y_shape": synthetic.y_shape,
    "wind_turbine": synthetic.wind_turbine,
    "box_building": synthetic.box_building,
}


def _loaded_as_planner_sees(source, scale: float) -> trimesh.Trimesh:
    mesh = trimesh.load(source, process=False) if not isinstance(source, trimesh.Trimesh) else source.copy()
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * scale, mesh.faces, process=False)
    mesh.merge_vertices()
    return mesh


def _check(source, params: dict, expected):
    scale = params.get("scale", 1.0)
    plan = planner_core.plan(source, params)
    doc = plan.to_json()
    mesh = _loaded_as_planner_sees(source, scale)
    assert doc["mesh"]["triangles"] == len(mesh.faces)
    figures = check_plan_document(doc, mesh)
    path = figures["path"]
    safe = doc["params"]["safe_distance"]
    stats = doc["stats"]

    # altitude: nothing below the ground plus the safe distance
    ground = doc["params"]["ground_z"]
    assert ground == pytest.approx(mesh.bounds[0][2])
    assert path[:, 2].min() >= ground + safe - 1e-6

    # clearance, by fcl: dense samples, and a capsule just inside the safe distance around each segment
    why = clearance_violation(FclClearance(mesh), path, safe, ground)
    assert why is None, why
    assert stats["min_clearance"] >= safe - 1e-3

    # coverage, recounted from the output viewpoints
    pos = [v["position"] for v in doc["viewpoints"]]
    dirs = [v["direction"] for v in doc["viewpoints"]]
    covered = recount_visible(mesh, pos, dirs, doc["params"]["fov_deg"], doc["params"]["max_range"])
    n = len(mesh.faces)
    recount, reported = int(covered.sum()), stats["covered_facets"]
    assert abs(recount - reported) <= max(3, 0.002 * n), f"recount {recount} vs reported {reported}"
    assert stats["coverage"] == pytest.approx(stats["covered_facets"] / n)
    area = mesh.area_faces
    assert stats["coverage_area"] == pytest.approx(area[covered].sum() / area.sum(), abs=0.01)
    floor = doc["params"]["coverage_target"] if expected == TARGET else expected
    assert stats["coverage_inspectable"] >= floor, f"coverage {stats['coverage_inspectable']:.4f} < {floor}"
    return doc


def test_every_shared_mesh_has_a_case(meshes_dir):
    assert set(SHARED_NAMES) == set(CASES), "add new shared meshes to CASES"


@pytest.mark.parametrize("name", sorted(CASES))
def test_shared_mesh(name, meshes_dir):
    params, expected = CASES[name]
    doc = _check(MESHES / name, params, expected)
    assert doc["stats"]["viewpoints"] > 0


@pytest.mark.parametrize("name", list(SYNTHETIC))
def test_synthetic_structure(name):
    doc = _check(SYNTHETIC[name](), {}, TARGET)
    assert doc["stats"]["coverage_inspectable"] >= 0.95


def test_recount_engines_agree_on_big_ben(meshes_dir):
    """The recount itself checked once with trimesh's pure-numpy ray engine (no Embree at all)."""
    mesh = _loaded_as_planner_sees(MESHES / "eth_bigben.stl", 1.0)
    doc = planner_core.plan(MESHES / "eth_bigben.stl").to_json()
    pos = [v["position"] for v in doc["viewpoints"]]
    dirs = [v["direction"] for v in doc["viewpoints"]]
    a = recount_visible(mesh, pos, dirs, 120.0, 30.0, engine="embree")
    b = recount_visible(mesh, pos, dirs, 120.0, 30.0, engine="numpy")
    assert abs(int(a.sum()) - int(b.sum())) <= 3
    assert abs(int(b.sum()) - doc["stats"]["covered_facets"]) <= 3

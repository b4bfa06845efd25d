"""The peers of issue 7, checked independently of planner_core's safety and visibility code.

Both baselines plan a small synthetic tower; python-fcl measures their clearance and trimesh's ray
queries recount their coverage (tests/core/independent.py), and the JSON row of bench.peer_case and
the document bench.run_peers writes have the shape the issue asks for. Negative controls show that
each check can fail.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import planner_core
from bench import run_peers
from bench.cases import build
from bench.baselines import plan_structure_scan, plan_two_stage
from bench.baselines.structure_scan import camera_footprint
from planner_core.params import PlanParams
from tests.conftest import REPO
from tests.core.independent import FclClearance, clearance_violation, recount_visible

# the quick tower of bench/cases.py, the one the subprocess check below plans too
MESH, PARAMS = build("tiny_tower")
M_KEYS = {"coverage", "coverage_area", "viewpoints", "path_length", "time_s", "min_clearance"}


@pytest.fixture(scope="module")
def case():
    params = PlanParams(**PARAMS)
    loaded = planner_core.load_mesh(MESH, params)
    surface = trimesh.Trimesh(np.asarray(loaded.surface.vertices), np.asarray(loaded.surface.faces), process=False)
    return loaded, params, surface, FclClearance(surface)


@pytest.fixture(scope="module")
def results(case):
    loaded, params, _, _ = case
    return {"structure_scan": plan_structure_scan(loaded, params),
            "two_stage": plan_two_stage(loaded, params)}


@pytest.mark.parametrize("method", ["structure_scan", "two_stage"])
def test_path_keeps_safe_distance(method, case, results):
    _, params, surface, fcl_check = case
    r = results[method]
    assert len(r.positions) > 0 and len(r.path) >= len(r.positions)
    why = clearance_violation(fcl_check, r.path, params.safe_distance, float(surface.bounds[0][2]))
    ok = why is None
    assert ok, f"{method}: {why}"
    assert r.stats["min_clearance"] >= params.safe_distance - 1e-3
    # every photo viewpoint is a point of the flown path, in flight order
    j = 0
    for p in r.positions:
        while j < len(r.path) and not np.allclose(r.path[j], p, atol=1e-9):
            j += 1
        assert j < len(r.path), f"{method}: viewpoint {p} is not flown (in order)"
    length = float(np.linalg.norm(np.diff(r.path, axis=0), axis=1).sum())
    assert r.stats["path_length"] == pytest.approx(length, rel=1e-9)


def test_clearance_check_can_fail(case, results):
    """Negative control: the same path pulled to a quarter of its distance from the tower's axis (0.4 m
    from its wall, safe_distance 1 m) is caught."""
    _, params, surface, fcl_check = case
    path = results["structure_scan"].path.copy()
    path[:, :2] *= 0.25
    ok = clearance_violation(fcl_check, path, params.safe_distance, float(surface.bounds[0][2])) is None
    assert not ok


@pytest.mark.parametrize("method", ["structure_scan", "two_stage"])
def test_reported_coverage_matches_independent_recount(method, case, results):
    _, params, surface, _ = case
    r = results[method]
    covered = recount_visible(surface, r.positions, r.directions, params.fov_deg, params.effective_max_range)
    n = len(surface.faces)
    reported = round(r.stats["coverage"] * n)
    assert abs(int(covered.sum()) - reported) <= max(3, 0.002 * n), f"recount {covered.sum()} vs reported {reported}"
    area = surface.area_faces
    assert r.stats["coverage_area"] == pytest.approx(area[covered].sum() / area.sum(), abs=0.01)
    assert r.stats["viewpoints"] == len(r.positions)
    assert np.allclose(np.linalg.norm(r.directions, axis=1), 1.0)


def test_recount_can_fail(case, results):
    """Negative control: half the two-stage viewpoints recount to visibly less than reported."""
    _, params, surface, _ = case
    r = results["two_stage"]
    half = slice(0, max(1, len(r.positions) // 2))
    covered = recount_visible(surface, r.positions[half], r.directions[half], params.fov_deg, params.effective_max_range)
    assert round(r.stats["coverage"] * len(surface.faces)) - int(covered.sum()) > max(3, 0.002 * len(surface.faces))


def test_two_stage_reaches_its_target(case, results):
    _, params, _, _ = case
    s = results["two_stage"].stats
    assert s["unreachable_dropped"] == 0
    assert s["coverage_inspectable"] >= params.coverage_target


def test_structure_scan_layers_follow_the_camera_calculator(case, results):
    """QGC's CameraCalc: layer height and photo spacing = footprint x (1 - 70 % overlap); layers span
    from the lowest flyable altitude to above the top; orbits at view_distance off the outline."""
    loaded, params, surface, _ = case
    r = results["structure_scan"]
    side = camera_footprint(params)
    assert r.stats["layer_height"] == pytest.approx(side * 0.3)
    assert r.stats["photo_spacing"] == pytest.approx(side * 0.3)
    z = np.unique(np.round(r.positions[:, 2], 6))
    assert z.min() == pytest.approx(float(surface.bounds[0][2]) + params.safe_distance)
    assert np.allclose(np.diff(z), r.stats["layer_height"])
    assert z.max() + r.stats["layer_height"] / 2.0 >= surface.bounds[1][2] - 1e-6
    # the tower is a 24-gon prism of circumradius 1.5 on the z axis: the flight polygon is its outline
    # offset by view_distance with mitred corners, so every photo lies between the offset inradius and
    # the offset corner, looking horizontally inward
    radial = np.linalg.norm(r.positions[:, :2], axis=1)
    assert radial.min() >= 1.5 * math.cos(math.pi / 24) + params.view_distance - 1e-6
    assert radial.max() <= 1.5 + params.view_distance / math.cos(math.pi / 24) + 1e-6
    assert np.allclose(r.directions[:, 2], 0.0)
    assert np.all(np.einsum("ij,ij->i", r.directions[:, :2], -r.positions[:, :2]) > 0)


def _check_row(row: dict, name: str):
    assert row["mesh"] == name and isinstance(row["triangles"], int) and row["triangles"] > 0
    assert set(row["methods"]) == {"spiral", "structure_scan", "two_stage"}
    for m, s in row["methods"].items():
        assert "error" not in s, f"{m}: {s.get('error')}"
        assert M_KEYS <= set(s), f"{m} lacks {M_KEYS - set(s)}"
        assert 0.0 < s["coverage"] <= 1.0 and 0.0 < s["coverage_area"] <= 1.0
        assert isinstance(s["viewpoints"], int) and s["viewpoints"] > 0
        assert s["path_length"] > 0 and s["time_s"] > 0
        assert s["min_clearance"] >= PARAMS["safe_distance"] - 1e-3


@pytest.mark.slow
def test_peer_case_json_row_and_results_document():
    """bench.peer_case, in its own process as bench.run_peers runs it, prints one JSON row; the
    document run_peers makes of it is {"meshes": [{"mesh", "triangles", "methods": {spiral,
    structure_scan, two_stage: M}}]} and its markdown has the ratios."""
    name = "tiny_tower"
    env = {**os.environ, "PEERS_REPEATS": "1", "PEERS_WARM_UP": "0"}
    r = subprocess.run([sys.executable, "-m", "bench.peer_case", name], capture_output=True, text=True,
                       cwd=REPO, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    row = json.loads(r.stdout.strip().splitlines()[-1])
    _check_row(row, name)
    assert row["methods"]["spiral"]["times_s"] and len(row["methods"]["two_stage"]["times_s"]) == 1

    doc = json.loads(json.dumps(run_peers.document([row], {"command": "test", "date": "now", "machine": "this",
                                                           "wall_s": 1.0})))
    assert set(doc) == {"meta", "meshes"} and [m["mesh"] for m in doc["meshes"]] == [name]
    _check_row(doc["meshes"][0], name)
    md = run_peers.markdown(doc)
    assert "## Ratios ours / baseline per mesh" in md and f"| {name} |" in md
    sp, ts = row["methods"]["spiral"], row["methods"]["two_stage"]
    assert f"{ts['time_s'] / sp['time_s']:.1f}x" in md


# --- the camera-grade case (issue 15) -------------------------------------------------------------

def test_multi_cover_gives_three_views_wherever_the_candidates_can():
    """A small synthetic case: 40 facets near the origin, 24 candidate photos on a 20 m circle 15 degrees
    apart (so any two of them are separate views), each seeing a random subset. Every facet that the
    whole candidate set sees 3 separate times is seen 3 separate times by the chosen photos (by the
    exact count the stats use), and the multi-cover takes fewer than all."""
    from bench.baselines.two_stage import greedy_multi_cover
    from planner_core.camera import views_per_facet

    rng = np.random.default_rng(3)
    centroids = rng.uniform(-0.5, 0.5, size=(40, 3))
    angle = np.radians(np.arange(24) * 15.0)
    positions = np.column_stack([20 * np.cos(angle), 20 * np.sin(angle), np.zeros(24)])
    seen = [np.sort(rng.choice(40, size=rng.integers(2, 9), replace=False)) for _ in range(24)]
    eligible = np.ones(40, bool)
    possible = views_per_facet(positions, seen, centroids, 3) >= 3
    assert 5 < possible.sum() < 40          # some facets cannot have 3 views: the case tests both kinds
    chosen = greedy_multi_cover(seen, positions, centroids, eligible, 3, 1.0, deadline=float("inf"))
    got = views_per_facet(positions[chosen], [seen[i] for i in chosen], centroids, 3)
    assert np.all(got[possible] >= 3), np.nonzero(possible & (got < 3))[0]
    assert len(chosen) < 24
    # a cover to one view takes fewer photos and leaves some of those facets short of 3 (the check can fail)
    single = greedy_multi_cover(seen, positions, centroids, eligible, 1, 1.0, deadline=float("inf"))
    short = views_per_facet(positions[single], [seen[i] for i in single], centroids, 3)
    assert len(single) < len(chosen) and np.any(short[possible] < 3)


def test_structure_scan_spacing_is_qgc_camera_calc():
    """CameraCalc by hand: Mavic 3E wide, 17.3 x 13.0 mm sensor, 12.29 mm lens. At 10 m the image is
    10 x 17.3 / 12.29 = 14.0765 m wide and 10 x 13.0 / 12.29 = 10.5777 m high; at 80 % along and 70 %
    across the trigger distance is 2.8153 m and the layer spacing 3.1733 m. At 5 mm/px the GSD is
    reached at 0.005 x 12.29 / (17.3 / 5280) = 18.7547 m, the whole frame at 18.7547 / sqrt(1 + 0.70383^2
    + 0.52888^2) = 14.0767 m: 19.8150 x 14.8899 m, so 3.9630 m and 4.4670 m."""
    from bench.baselines.structure_scan import camera_calc, scan_spacing
    from planner_core.camera import PRESETS

    trigger, layer = camera_calc(PRESETS["mavic3e_wide"], 10.0, 0.8, 0.7)
    assert trigger == pytest.approx(2.8153, abs=1e-3) and layer == pytest.approx(3.1733, abs=1e-3)
    params = PlanParams(camera="mavic3e_wide", gsd_mm=5.0, max_incidence_deg=60.0, min_views=3)
    assert params.view_distance == pytest.approx(14.0767, abs=1e-3)
    trigger, layer = scan_spacing(params)
    assert trigger == pytest.approx(3.9630, abs=1e-3) and layer == pytest.approx(4.4670, abs=1e-3)
    # the paper's cone keeps QGC's 70/70 on the inscribed square
    cone = PlanParams(**PARAMS)
    side = camera_footprint(cone)
    assert scan_spacing(cone) == pytest.approx((0.3 * side, 0.3 * side))


def test_camera_grade_section_of_the_markdown():
    """peers.md renders the camera_grade key of peers.json beside the paper-mode tables: each method's
    figures, ours over the two-stage's path, and the meshes not run with their reason."""
    figures = {"coverage_1view": 0.9, "coverage_3view": 0.8, "viewpoints": 10, "path_length": 110.0, "time_s": 1.0,
               "min_clearance": 2.0}
    doc = json.loads((REPO / "bench" / "results" / "peers.json").read_text())
    doc["camera_grade"] = {
        "camera": {"preset": "mavic3e_wide", **PRESETS_DUMP}, "gsd_mm": 5, "max_incidence_deg": 60, "min_views": 3,
        "meta": {"command": "c", "date": "d", "wall_s": 1.0}, "not_run": {"aco_model1.stl": "too slow"},
        "meshes": [{"mesh": "m.stl", "triangles": 12, "methods": {
            "spiral": figures, "structure_scan": figures, "two_stage": dict(figures, path_length=100.0, coverage_3view=0.75)}}]}
    md = run_peers.markdown(doc)
    assert "## Camera-grade case" in md and "## Figures" in md
    row = next(line for line in md.splitlines() if line.startswith("| m.stl | 12 | spiral"))
    assert "| 0.900 | 0.800 | 10 | 110.0 |" in row and "| 1.10 | +5.0 pt |" in row
    assert "- aco_model1.stl: too slow" in md
    assert "Rows by run" not in md          # one run: the command line's date is every row's
    # a subset run keeps the other meshes' rows: the markdown says which rows are from which run
    doc["camera_grade"]["meshes"] = [dict(doc["camera_grade"]["meshes"][0], run="run A"),
                                     dict(doc["camera_grade"]["meshes"][0], mesh="n.stl", run="run B")]
    md = run_peers.markdown(doc)
    assert "- run of run A: m.stl" in md and "- run of run B: n.stl" in md


PRESETS_DUMP = {"sensor_width_mm": 17.3, "sensor_height_mm": 13.0, "focal_length_mm": 12.29, "image_width_px": 5280,
                "image_height_px": 3956}

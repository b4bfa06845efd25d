"""What every method of the peers benchmark shares with our planner: planner_core's models, built the
same way planner_core.stages builds them, and the same flown-path bookkeeping.

A baseline differs from ours only in how it chooses and orders viewpoints. Everything else is
planner_core's own code: the occupancy and exact clearance (SafetyModel: safe_distance from the
structure, nothing below ground_z + safe_distance, ground at the mesh's lowest z), the camera
(VisibilityModel: fov_deg cone, max_range = 1.5 x view_distance unless set), the airspace (the altitude
ceiling and keep-out volumes of the parameters, planner_core.surroundings, as ours flies under), the coverage count
(facets of the mesh as loaded, and their area) and the certified connections (segments_clear, else
DetourPlanner.find, else the viewpoint is dropped as unreachable and counted: planner_core.route.finalize).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from planner_core.camera import CameraVisibility, camera_coverage
from planner_core.load import LoadedMesh
from planner_core.occupancy import build_occupancy, check_voxel_grid, oriented_facets
from planner_core.params import PlanParams
from planner_core.raycast import RayCaster
from planner_core.route import DetourPlanner, Stop, finalize
from planner_core.safety import SafetyModel
from planner_core.surroundings import Surroundings
from planner_core.visibility import VisibilityModel, visibility_model


@dataclass
class Models:
    """planner_core's models for one loaded mesh and one parameter set."""

    params: PlanParams
    V: np.ndarray
    F: np.ndarray
    ground_z: float
    voxel: float
    caster: RayCaster
    occupancy: object
    safety: SafetyModel
    vis: VisibilityModel
    detours: DetourPlanner
    normals: np.ndarray          # outward unit facet normals (oriented by the occupancy)
    centres: np.ndarray
    inspectable: np.ndarray      # bool per facet: not resting on / facing the ground below flyable air
    areas: np.ndarray

    @property
    def n_facets(self) -> int:
        return len(self.F)


def build_models(loaded: LoadedMesh, params: PlanParams) -> Models:
    """The models exactly as the planner's stages (planner_core.stages) build them (same voxel, ground,
    clearance, ceiling, camera, detour grid and detour time budget)."""
    surface = loaded.surface
    V, F = np.asarray(surface.vertices), np.asarray(surface.faces)
    ground_z = float(params.ground_z) if params.ground_z is not None else float(surface.bounds[0][2])
    voxel = check_voxel_grid(surface.extents, params)
    caster = RayCaster(V, F)
    occ = build_occupancy(V, F, voxel, caster)
    # outward normals and the inspectable facets: the pipeline's own definition
    normal, centre, ground_facets = oriented_facets(V, F, occ, ground_z, params.safe_distance)
    safety = SafetyModel(V, F, occ, params.safe_distance, ground_z)
    vis = visibility_model(loaded, V, F, caster, normal, params)
    # the same airspace as ours: no viewpoint or connection above the ceiling (a baseline that flew over
    # a 131 m cooling tower's rim into its hollow planned for another airspace than ours)
    Surroundings(params, ground_z).attach(safety, vis, voxel)
    detours = DetourPlanner(safety, surface.bounds, margin=params.view_distance + 2 * params.safe_distance)
    return Models(params, V, F, ground_z, voxel, caster, occ, safety, vis, detours, normal, centre,
                  ~ground_facets, np.asarray(surface.area_faces))


@dataclass
class Result:
    """One method's plan on one mesh: the flown polyline and its viewpoints, and the figures."""

    method: str
    path: np.ndarray                      # (n, 3) flown polyline, viewpoints and bare waypoints
    positions: np.ndarray                 # (k, 3) photo viewpoints, in flight order
    directions: np.ndarray                # (k, 3) unit view directions
    stats: dict = field(default_factory=dict)


def fly(method: str, models: Models, positions: np.ndarray, directions: np.ndarray, seen: list[np.ndarray],
        waypoints_after: dict[int, list[np.ndarray]] | None = None, started: float | None = None,
        counters: dict | None = None) -> Result:
    """Certify the ordered viewpoints as one flown path (detours where needed, their length counted;
    unreachable viewpoints dropped and counted, planner_core.route.finalize), then count coverage,
    length and clearance from what is flown. `waypoints_after[i]`: bare waypoints flown after
    viewpoint i (e.g. an orbit's closing point)."""
    waypoints_after = waypoints_after or {}
    stops: list[Stop] = []
    for i, p in enumerate(positions):
        stops.append(Stop(i, np.asarray(p, float)))
        stops += [Stop(None, np.asarray(w, float)) for w in waypoints_after.get(i, [])]
    models.detours.deadline = time.perf_counter() + models.params.detour_time_s
    stops, dropped, n_detours = finalize(stops, models.safety, models.detours)
    order = [s.vp for s in stops if s.vp is not None]
    path = np.array([s.point for s in stops]) if stops else np.zeros((0, 3))
    covered = np.zeros(models.n_facets, bool)
    camera_stats = {}
    if isinstance(models.vis, CameraVisibility):
        # camera-grade: planner_core's own count (the exact distinct views per facet), as the plan's stats
        flown = np.asarray(positions, float).reshape(-1, 3)[order]
        cam, covered, _ = camera_coverage(flown, [seen[i] for i in order], models.vis, models.params.min_views,
                                          models.inspectable)
        camera_stats = {"coverage_1view": cam["coverage_by_views"]["1"], "coverage_3view": cam["coverage_by_views"]["3"],
                        "coverage_by_views": cam["coverage_by_views"], "gsd_mm": cam["gsd_mm"]}
    else:
        for i in order:
            covered[seen[i]] = True
    total_area = float(models.areas.sum())
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0
    stats = {
        "coverage": float(covered.mean()),
        "coverage_area": float(models.areas[covered].sum() / total_area) if total_area > 0 else 0.0,
        "coverage_inspectable": float(covered[models.inspectable].mean()) if models.inspectable.any() else 1.0,
        "viewpoints": len(order),
        "path_length": length,
        "min_clearance": float(models.safety.min_clearance(path)) if len(path) else float("nan"),
        "detours": int(n_detours),
        "unreachable_dropped": len(dropped),
        "detour_budget_exhausted": bool(models.detours.budget_exhausted),
        **camera_stats,
        **(counters or {}),
    }
    if started is not None:
        stats["time_s"] = time.perf_counter() - started
    return Result(method, path, np.asarray(positions)[order].reshape(-1, 3),
                  np.asarray(directions)[order].reshape(-1, 3), stats)

"""Skeleton-guided spiral coverage planner: geometry in, plan out. No web, queue or database code."""

from .errors import InputError, MeshError, PlannerError, PlanningFailed
from .load import LoadedMesh, load_mesh
from .params import PlanParams
from .types import SCHEMA, Plan

__all__ = ["plan", "Plan", "PlanParams", "load_mesh", "LoadedMesh", "PlannerError", "InputError",
           "MeshError", "PlanningFailed", "SCHEMA"]


def plan(mesh, params: PlanParams | dict | None = None, progress=None, filename: str | None = None) -> Plan:
    """Plan an inspection flight. `mesh`: a path, file bytes, a trimesh.Trimesh or a LoadedMesh.

    `progress(stage, fraction)` is called as stages advance (fraction of the whole, 0..1).
    Raises InputError (bad mesh or parameters) or PlanningFailed (no safe plan).
    """
    from .pipeline import run_pipeline

    return run_pipeline(mesh, params, progress=progress, filename=filename)

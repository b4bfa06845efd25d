"""The peers of issue 7: a QGroundControl-style structure scan and the two-stage planner (set cover
+ TSP), built on planner_core's loading, visibility, safety and detour code."""

from .common import Result, build_models
from .structure_scan import plan_structure_scan
from .two_stage import plan_two_stage

__all__ = ["Result", "build_models", "plan_structure_scan", "plan_two_stage"]

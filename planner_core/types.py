"""Typed data passed between the pipeline stages."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

SCHEMA = "spiral-inspect/plan@1"


@dataclass
class Occupancy:
    """Solid voxels of the structure: `solid[i, j, k]` covers origin + voxel * [i, j, k] .. +1."""

    solid: np.ndarray            # bool (nx, ny, nz)
    origin: np.ndarray           # (3,) metres, corner of voxel (0, 0, 0)
    voxel: float                 # edge, metres

    def index(self, points: np.ndarray) -> np.ndarray:
        return np.floor((np.asarray(points, dtype=np.float64) - self.origin) / self.voxel).astype(np.int64)

    def occupied(self, points: np.ndarray) -> np.ndarray:
        """True where a point falls in a solid voxel (points outside the grid are free)."""
        idx = self.index(np.atleast_2d(points))
        shape = np.array(self.solid.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=1)
        out = np.zeros(len(idx), dtype=bool)
        ii = idx[inside]
        out[inside] = self.solid[ii[:, 0], ii[:, 1], ii[:, 2]]
        return out


@dataclass
class Skeleton:
    """Simple curves split at branch nodes. `curve_nodes[c] = (start node, end node)`."""

    curves: list[np.ndarray]     # each (n, 3) ordered polyline, metres
    nodes: np.ndarray            # (k, 3) endpoints and branch nodes
    curve_nodes: np.ndarray      # (c, 2) int
    primary: int = 0             # index of the curve that starts lowest

    def node_degree(self) -> np.ndarray:
        return np.bincount(self.curve_nodes.ravel(), minlength=len(self.nodes))


@dataclass
class Viewpoints:
    """Candidate or selected viewpoints; row i of every array describes viewpoint i."""

    position: np.ndarray         # (k, 3) camera centre, metres
    direction: np.ndarray        # (k, 3) unit view direction
    target: np.ndarray           # (k, 3) the surface point looked at
    curve: np.ndarray            # (k,) skeleton curve it came from, -1 for gap fill
    sample: np.ndarray           # (k,) order along the curve (float: densified samples sit between)
    side: np.ndarray             # (k,) +1 / -1: which spiral of a branch's double spiral; 0 for gap fill

    def __len__(self) -> int:
        return int(len(self.position))

    def take(self, idx) -> "Viewpoints":
        idx = np.asarray(idx)
        return Viewpoints(self.position[idx], self.direction[idx], self.target[idx],
                          self.curve[idx], self.sample[idx], self.side[idx])

    @staticmethod
    def concat(parts: list["Viewpoints"]) -> "Viewpoints":
        parts = [p for p in parts if len(p)]
        if not parts:
            return Viewpoints.empty()
        return Viewpoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                            ("position", "direction", "target", "curve", "sample", "side")))

    @staticmethod
    def empty() -> "Viewpoints":
        z3 = np.zeros((0, 3))
        return Viewpoints(z3, z3.copy(), z3.copy(), np.zeros(0, int), np.zeros(0), np.zeros(0, int))


class ViewpointPool:
    """Every viewpoint generated so far, what each sees (facet indices), and whether it is still in the plan."""

    def __init__(self):
        self.vps = Viewpoints.empty()
        self.seen: list[np.ndarray] = []
        self.alive = np.zeros(0, bool)

    def add(self, vps: Viewpoints, seen: list[np.ndarray]) -> np.ndarray:
        """Add viewpoints (alive) with their facet lists; returns their indices in the pool."""
        start = len(self.vps)
        self.vps = Viewpoints.concat([self.vps, vps])
        self.seen += list(seen)
        self.alive = np.concatenate([self.alive, np.ones(len(vps), bool)])
        return np.arange(start, start + len(vps))

    def covered(self, n_facets: int) -> np.ndarray:
        """Facets seen by the alive viewpoints (bool per facet)."""
        return self.covered_by(np.nonzero(self.alive)[0], n_facets)

    def covered_by(self, vps, n_facets: int) -> np.ndarray:
        """Facets seen by the given viewpoints (bool per facet)."""
        out = np.zeros(n_facets, bool)
        for i in vps:
            out[self.seen[i]] = True
        return out


@dataclass
class Route:
    """The flown polyline: `path_viewpoints[j]` is the viewpoint index path[j] is, or None."""

    path: np.ndarray                         # (p, 3)
    path_viewpoints: list[int | None]
    dropped: list[int] = field(default_factory=list)   # viewpoints that could not be reached safely

    @property
    def length(self) -> float:
        if len(self.path) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.path, axis=0), axis=1).sum())


@dataclass
class PlanStats:
    """The plan document's `stats`, recounted from what is flown; `to_json()` keeps the field order."""

    coverage: float                 # share of all facets seen (the paper's measure)
    coverage_area: float            # share of the surface area seen
    covered_facets: int             # facets seen by the flown viewpoints
    facets: int                     # facets of the mesh as loaded
    uncovered_facets: int           # facets seen by none
    coverage_inspectable: float     # share of the inspectable facets seen: what coverage_target asks for
    ground_facets: int              # facets resting on or facing the ground below the lowest flyable altitude
    viewpoints: int                 # viewpoints flown
    path_length: float              # metres along the path (without transits to and from take-off)
    min_clearance: float            # metres: least distance from the path to the structure
    coverage_first_pass: float      # coverage_inspectable of the first spiral pass alone
    sight_survey: dict | None       # why the unseen are unseen (coverage.sight_survey); None when the target is reached
    coverage_in_sight: float | None  # estimated share of the inspectable facets in sight at all; None likewise
    densified: bool                 # half-step samples were added because the first pass fell short
    skeleton_curves: int            # curves of the skeleton, split at branch nodes
    voxel_size: float               # metres: the occupancy voxel edge used
    rays_cast: int                  # visibility rays cast
    candidates: int                 # spiral viewpoints generated, over every pass and retry
    pushed: int                     # of them, moved out to a safe position
    unsafe_dropped: int             # of them, dropped with no safe position near
    blind_dropped: int              # of them, dropped for seeing no facet
    untangle_moves: int             # 2-opt and relocation moves on the stop order
    pruned_any_bypass: int          # 1 when the order flown was pruned whatever the bypass, 0 when through certified ones only
    gap_fill_viewpoints: int        # viewpoints added by gap filling
    pruned: int                     # viewpoints pruned as redundant
    detours: int                    # detours inserted where a straight segment is unsafe
    unreachable_dropped: int        # viewpoints dropped because no safe path reaches them
    branch_retries: int             # branches whose start angle was turned for a safe entry
    sorties: int                    # missions, each from and back to the take-off point
    sortie_flight_time_s: list[float]   # estimated flight time of each sortie, seconds
    flight_time_s: float            # their sum, seconds
    # the surroundings (issue 13: planner_core/surroundings.py)
    ceiling_lowered: int            # spiral viewpoints over the altitude ceiling, moved down under it
    ceiling_dropped: int            # of them, then dropped as unsafe or blind
    obstacle_displaced: int         # spiral viewpoints within safe_distance of an obstacle, moved out
    obstacle_dropped: int           # spiral viewpoints within safe_distance of an obstacle, dropped
    ceiling: dict                   # the ceiling in force (airspace.Ceiling.to_json: rule, metres, mesh-frame z)
    highest_waypoint_m: float | None    # metres above the take-off ground: the highest point flown, transits included
    ceiling_lost_facets: int        # inspectable facets the ceiling puts out of reach (and the plan misses)
    obstacles: int                  # obstacles around the structure (meshes and keep-out volumes)
    timings: dict[str, float]       # seconds per stage and in total: the one member that differs run to run
    warnings: list[str]             # everything dropped, clipped or out of reach, in words
    # camera-grade plans only (params.camera; absent from a paper-mode document): coverage above counts
    # facets with min_views separate qualifying views
    coverage_by_views: dict[str, float] | None = None     # {"1", "2", "3"}: share of facets with that many views
    coverage_inspectable_by_views: dict[str, float] | None = None   # the same over the inspectable facets
    gsd_mm: dict[str, float] | None = None         # {median, p95} of the covered facets' finest GSD, mm/px
    incidence_deg: dict[str, float] | None = None  # {median, p95} of their least incidence angle, degrees
    gimbal_moved: int | None = None     # spiral viewpoints moved to a pitch within the gimbal's range
    gimbal_dropped: int | None = None   # spiral viewpoints dropped for want of a safe pitch within it
    preselection_dropped: int | None = None   # route photos the set multi-cover left out before pruning

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)
                if not (f.name in CAMERA_STATS and getattr(self, f.name) is None)}


CAMERA_STATS = ("coverage_by_views", "coverage_inspectable_by_views", "gsd_mm", "incidence_deg", "gimbal_moved",
                "gimbal_dropped", "preselection_dropped")


@dataclass
class Plan:
    """The planner's result. `to_json()` is the `spiral-inspect/plan@1` document."""

    params: dict
    mesh: dict
    skeleton: Skeleton
    viewpoints: Viewpoints
    route: Route
    plan_stats: PlanStats
    facet_covered: np.ndarray      # (N,) bool, per facet of the mesh as loaded
    extras: dict = field(default_factory=dict)   # further top-level members (e.g. sorties)
    # with a camera: per facet the finest GSD (mm/px) of the photos covering it, inf where none does
    facet_gsd_mm: np.ndarray | None = None

    @property
    def stats(self) -> dict:
        """The document's `stats` member (plan_stats as JSON), for the readers of the document's shape."""
        return self.plan_stats.to_json()

    def to_json(self) -> dict:
        def r(a):
            return np.round(np.asarray(a, dtype=np.float64), 6).tolist()

        doc = {
            "schema": SCHEMA,
            "units": "m",
            "params": self.params,
            "mesh": self.mesh,
            "skeleton": {"curves": [r(c) for c in self.skeleton.curves], "primary": int(self.skeleton.primary)},
            "viewpoints": [
                {"index": i, "position": r(self.viewpoints.position[i]), "direction": r(self.viewpoints.direction[i]),
                 "curve": int(self.viewpoints.curve[i])}
                for i in range(len(self.viewpoints))
            ],
            "path": r(self.route.path),
            "path_viewpoints": [None if v is None else int(v) for v in self.route.path_viewpoints],
            "stats": self.plan_stats.to_json(),
        }
        doc.update(self.extras)
        return doc

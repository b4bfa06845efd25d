"""The pipeline's stages, in the order pipeline.STAGES runs them, and the typed values they hand on.

Each stage is a function of the plan run (`PlanRun`: the parameters, the books and what the stages
before it made) that returns its product; the runner stores the product on the run under the name
its Stage entry gives. The algorithms live in the stage modules (load, occupancy, skeleton,
viewpoints, safety, visibility, coverage, route, sorties); this module only joins them.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import camera as cam
from .coverage import fill_gaps, sight_survey, survey_message
from .errors import PlanningFailed
from .load import LoadedMesh, load_mesh
from .occupancy import build_occupancy, check_voxel_grid, longest_edges, oriented_facets
from .params import PlanParams
from .raycast import RayCaster
from .route import ROUTE_ORDERS, DetourPlanner, OrderedStops, RouteBuilder, Stop, finalize, insertion_index
from .safety import SafetyModel
from .selection import select_photos
from .skeleton import extract_skeleton
from .obstacles import load_obstacles
from .sorties import Sortie, clear_takeoff, make_connect, sorties_json, sorties_stats, split_sorties
from .surroundings import Surroundings
from .types import Occupancy, Plan, PlanStats, Route, Skeleton, ViewpointPool, Viewpoints
from .viewpoints import spiral_viewpoints
from .visibility import VisibilityModel, visibility_model


# camera-grade: the share of the inspectable facets past coverage_target that the photo preselection aims at
SELECTION_MARGIN = 0.005


@dataclass
class Books:
    """Timings (seconds per stage), counters and warnings of one plan."""

    timings: dict[str, float] = field(default_factory=dict)
    counters: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    booked_elsewhere: float = 0.0   # seconds of the running stage booked under another timing key

    def add_time(self, key: str, seconds: float) -> None:
        self.timings[key] = round(self.timings.get(key, 0.0) + seconds, 4)

    @contextmanager
    def timed(self, key: str):
        """Time the block under `key` instead of the running stage (e.g. safety within the route's retries)."""
        started = time.perf_counter()
        try:
            yield
        finally:
            seconds = time.perf_counter() - started
            self.add_time(key, seconds)
            self.booked_elsewhere += seconds

    def count(self, key: str, n: int) -> None:
        self.counters[key] = self.counters.get(key, 0) + n


class Progress:
    """`callback(stage, fraction of the whole plan)`, never going back."""

    def __init__(self, callback: Callable[[str, float], None] | None):
        self.callback = callback
        self.reported = 0.0

    def report(self, stage: str, fraction: float) -> None:
        self.reported = max(self.reported, fraction)
        if self.callback is not None:
            self.callback(stage, self.reported)

    def within(self, stage: str, lo: float, hi: float) -> Callable[[float], None] | None:
        """A callback for the share done of a stage that ends the span lo..hi (None without a callback)."""
        if self.callback is None:
            return None
        return lambda done: self.report(stage, lo + (hi - lo) * done)


@dataclass
class Surface:
    """The mesh as loaded, the ground and the voxel edge."""

    loaded: LoadedMesh
    vertices: np.ndarray
    faces: np.ndarray
    ground_z: float          # metres
    voxel: float             # metres, the occupancy voxel edge
    world: Surroundings      # the ceiling, the obstacles and the crew's ground (issue 13)

    @property
    def n_facets(self) -> int:
        return len(self.faces)


@dataclass
class Structure:
    """The structure's occupancy, its ray caster and which facets can be inspected from the air."""

    caster: RayCaster
    occupancy: Occupancy
    judged_normals: np.ndarray   # (F, 3) facet normals as the occupancy judges them (outward)
    ground_facets: np.ndarray    # (F,) bool: resting on or facing the ground below the flyable altitude

    @property
    def inspectable(self) -> np.ndarray:
        return ~self.ground_facets

    def inspectable_share(self, covered: np.ndarray) -> float:
        inspectable = self.inspectable
        return float(covered[inspectable].mean()) if inspectable.any() else 1.0


class ViewpointSource:
    """Spiral viewpoints of the skeleton, moved to safety and kept when they see something: the first
    pass, the densification and the route's retries all generate through this."""

    def __init__(self, skeleton: Skeleton, structure: Structure, safety: SafetyModel, vis: VisibilityModel,
                 params: PlanParams, books: Books, world: Surroundings):
        self.skeleton, self.structure, self.safety, self.vis = skeleton, structure, safety, vis
        self.params, self.books, self.world = params, books, world

    def generate(self, curves=None, offsets=None, sample_offset: float = 0.0,
                 on_batch=None) -> tuple[Viewpoints, list[np.ndarray]]:
        p = self.params
        cand = spiral_viewpoints(self.skeleton, self.structure.caster, self.structure.occupancy, p.view_distance,
                                 p.curve_step, p.angle_step_deg, p.start_angle_deg, curves=curves,
                                 start_offsets_deg=offsets, sample_offset=sample_offset)
        with self.books.timed("safety"):
            safe, info = self.safety.filter_viewpoints(self.world.screen(cand), p.view_distance)
            self.world.account(info)
            if p.camera is not None:
                # a pose the gimbal cannot take is moved about its target or dropped, and counted
                safe, moved, kept = cam.enforce_gimbal(safe, p.gimbal_pitch_min_deg, p.gimbal_pitch_max_deg,
                                                       self.safety.points_ok)
                self.world.keep(kept)
                self.books.count("gimbal_moved", moved)
                self.books.count("gimbal_dropped", int((~kept).sum()))
        with self.books.timed("visibility"):
            seen = self.vis.visible_facets(safe.position, safe.direction, on_batch=on_batch)
            keep = np.array([len(s) > 0 for s in seen], bool)
        self.world.account_seen(keep)
        for key, n in (("candidates", len(cand)), ("pushed", info["pushed"]), ("unsafe_dropped", info["dropped"]),
                       ("blind_dropped", int((~keep).sum()))):
            self.books.count(key, n)
        return safe.take(np.nonzero(keep)[0]), [s for s, k in zip(seen, keep) if k]


def coverage_of(pool: ViewpointPool, vis: VisibilityModel, min_views: int | None, vps):
    """What viewpoints `vps` (pool indices) count toward the target: the facets they see (bool per
    facet, the paper's) or, with a camera (min_views given), a camera.ViewTally of separate views."""
    vps = list(vps)
    if min_views is None:
        return pool.covered_by(vps, len(vis.faces))
    return cam.ViewTally.of(pool.vps.position[vps], [pool.seen[i] for i in vps], vis.centroids, min_views)


def covered_facets(tally) -> np.ndarray:
    """The facets a coverage_of count has covered (bool per facet)."""
    return tally if isinstance(tally, np.ndarray) else tally.covered


@dataclass
class Sighting:
    """The viewpoints generated so far (the pool), the models that judge them and their source."""

    safety: SafetyModel
    vis: VisibilityModel
    source: ViewpointSource
    pool: ViewpointPool
    first_pass: float            # coverage_inspectable of the first pass
    sample_offsets: tuple[float, ...] = (0.0,)   # the samples of each curve: (0.0, 0.5) once densified
    min_views: int | None = None  # with a camera: the separate views each facet needs
    # with a camera: the first pass's viewpoints (pool indices) and their camera.SightPairs
    first_vps: np.ndarray | None = None
    first_sight: cam.SightPairs | None = None

    def coverage_of(self, vps):
        return coverage_of(self.pool, self.vis, self.min_views, vps)

    def sight_pairs(self, vps: list[int]) -> cam.SightPairs | None:
        """The SightPairs of viewpoints `vps` (pool indices) from the first pass's, None when some of them
        came later (a retried curve, the densified samples)."""
        if self.first_sight is None:
            return None
        at = np.full(len(self.pool.alive), -1, np.int64)
        at[self.first_vps] = np.arange(len(self.first_vps))
        mine = at[np.asarray(vps, dtype=np.int64)]
        return None if np.any(mine < 0) else self.first_sight.among(mine)

    def views_book(self):
        """Pruning's book (route.prune_route's `views`): None for the paper's, camera.KeptViews with a camera."""
        if self.min_views is None:
            return None
        pool, vis, need = self.pool, self.vis, self.min_views
        made: dict[tuple, cam.KeptViews] = {}   # the pruning runs of one stop list share the setup

        def book(stops):
            photos = tuple(s.vp for s in stops if s.vp is not None)
            if photos not in made:
                made.clear()
                made[photos] = cam.KeptViews(list(photos), pool.vps.position[list(photos)], lambda i: pool.seen[i],
                                             vis.centroids, need)
            return made[photos].copy()

        return book

    def regenerate(self, c: int, offset_deg: float) -> bool:
        """Curve c's viewpoints again with its start angle turned by offset_deg (the route's retry);
        whether any remain."""
        pool = self.pool
        pool.alive[pool.vps.curve == c] = False
        for off in self.sample_offsets:
            pool.add(*self.source.generate(curves=[c], offsets={c: offset_deg}, sample_offset=off))
        return bool(np.any(pool.alive & (pool.vps.curve == c)))


@dataclass
class SpiralRoute:
    stops: list[Stop]
    branch_retries: int          # branches whose start angle was turned


@dataclass
class Certified:
    """The stops with every segment certified (detour points included), and what could not be reached."""

    stops: list[Stop]
    dropped: list[int]           # pool indices of the viewpoints dropped as unreachable
    detours: DetourPlanner

    def joined_to_route(self):
        """A test of points (points -> bools): free space the detour grid joins to the route's first
        stop; None where the route needed no detours (its air was never in question, and the grid is
        not built for it)."""
        if self.detours.free is None or not self.stops:
            return None
        return self.detours.reachable_from(self.stops[0].point)


@dataclass
class Sorties:
    sorties: list[Sortie]
    takeoff: np.ndarray | None   # the effective take-off point (given or chosen)


@dataclass
class PlanRun:
    """One plan in the making: its input, books and the products of the stages run so far."""

    params: PlanParams
    source: object               # a path, file bytes, a trimesh.Trimesh or a LoadedMesh
    filename: str | None
    books: Books
    progress: Progress
    obstacles: tuple = ()        # obstacle meshes, each as `source` or a (bytes, filename) pair
    span: tuple[float, float] = (0.0, 0.0)   # the running stage's share of the whole plan
    surface: Surface | None = None
    structure: Structure | None = None
    skeleton: Skeleton | None = None
    sighting: Sighting | None = None
    densified: bool = False
    spiral: SpiralRoute | None = None
    ordered: OrderedStops | None = None
    certified: Certified | None = None
    sorties: Sorties | None = None
    plan: Plan | None = None


def load(run: PlanRun) -> Surface:
    params = run.params
    loaded = run.source if isinstance(run.source, LoadedMesh) else load_mesh(run.source, params, filename=run.filename)
    run.books.warnings += loaded.warnings
    surface = loaded.surface
    ground_z = float(params.ground_z) if params.ground_z is not None else float(surface.bounds[0][2])
    voxel = check_voxel_grid(surface.extents, params)
    world = Surroundings(params, ground_z, load_obstacles(run.obstacles, params))
    return Surface(loaded, np.asarray(surface.vertices), np.asarray(surface.faces), ground_z, voxel, world)


def occupancy(run: PlanRun) -> Structure:
    s = run.surface
    caster = RayCaster(s.vertices, s.faces)
    occ = build_occupancy(s.vertices, s.faces, s.voxel, caster)
    judged_normals, _, ground_facets = oriented_facets(s.vertices, s.faces, occ, s.ground_z, run.params.safe_distance)
    return Structure(caster, occ, judged_normals, ground_facets)


def skeleton(run: PlanRun) -> Skeleton:
    return extract_skeleton(run.structure.occupancy, run.params.view_distance)


def first_pass(run: PlanRun) -> Sighting:
    """The paper's spiral viewpoints, made safe, with what each sees."""
    s, st, params = run.surface, run.structure, run.params
    safety = SafetyModel(s.vertices, s.faces, st.occupancy, params.safe_distance, s.ground_z)
    vis = visibility_model(s.loaded, s.vertices, s.faces, st.caster, st.judged_normals, params)
    s.world.attach(safety, vis, s.voxel)
    source = ViewpointSource(run.skeleton, st, safety, vis, params, run.books, s.world)
    pool = ViewpointPool()
    # its ray batches are most of a big mesh's plan: their share done is reported as it goes
    pool.add(*source.generate(on_batch=run.progress.within("visibility", *run.span)))
    vps = np.nonzero(pool.alive)[0]
    if params.camera is None:
        return Sighting(safety, vis, source, pool, st.inspectable_share(coverage_of(pool, vis, None, vps)))
    # the lines of sight of every candidate, once: the tally here and the preselection's setup share them
    sight = cam.SightPairs.of(pool.vps.position[vps], [pool.seen[i] for i in vps], vis.centroids)
    first = cam.ViewTally.of_pairs(sight, vis.centroids, params.min_views).covered
    return Sighting(safety, vis, source, pool, st.inspectable_share(first), min_views=params.min_views,
                    first_vps=vps, first_sight=sight)


def densify(run: PlanRun) -> bool:
    """Half-step samples between the regular ones, when the first pass falls short (the spiral order stays)."""
    sighting = run.sighting
    if sighting.first_pass >= run.params.coverage_target:
        return False
    sighting.pool.add(*sighting.source.generate(sample_offset=0.5))
    sighting.sample_offsets = (0.0, 0.5)
    return True


def spiral_route(run: PlanRun) -> SpiralRoute:
    """The paper's joining, with the turned start angle on an unsafe entry; the pool keeps only what is flown."""
    sighting = run.sighting
    pool = sighting.pool
    builder = RouteBuilder(run.skeleton, sighting.safety, run.params.view_distance, regenerate=sighting.regenerate)
    stops = builder.assemble(lambda: (pool.vps, pool.alive))
    pool.alive[:] = False
    pool.alive[list({s.vp for s in stops if s.vp is not None})] = True
    return SpiralRoute(stops, len(builder.retries))


def _insert_gap_viewpoints(stops: list[Stop], pool: ViewpointPool, vps: Viewpoints, seen: list[np.ndarray]) -> None:
    """Add gap-filling viewpoints to the pool and each to the route where it lengthens it least."""
    # the points kept as an array beside the list: a route of many thousand stops is not converted per insertion
    pts = np.array([s.point for s in stops], dtype=np.float64).reshape(-1, 3)
    for idx in pool.add(vps, seen):
        p = pool.vps.position[idx]
        at = insertion_index(pts, p)
        stops.insert(at, Stop(int(idx), p))
        pts = np.insert(pts, at, p, axis=0)


def _preselect(stops: list[Stop], sighting: Sighting, inspectable: np.ndarray, goal: float,
               books: Books) -> tuple[list[Stop], cam.ViewTally]:
    """Camera-grade: the route's photos a set multi-cover takes (selection.select_photos) until `goal`
    of the inspectable facets have min_views, in route order, and the views they give; the other photos
    and the bare waypoints between them leave the route (counted as `preselection_dropped`). Where the
    photos fall short of the goal the cover goes on until no photo adds a view: those left add none
    to the views taken, and pruning and untangling a route of every candidate grow with its length."""
    pool = sighting.pool
    photos = list(dict.fromkeys(s.vp for s in stops if s.vp is not None))
    chosen, tally = select_photos(pool.vps.position[photos], [pool.seen[i] for i in photos], sighting.vis.centroids,
                                  sighting.min_views, inspectable, goal, sight=sighting.sight_pairs(photos))
    keep = {photos[i] for i in chosen}
    dropped = [vp for vp in photos if vp not in keep]
    pool.alive[dropped] = False
    books.count("preselection_dropped", len(dropped))
    return [s for s in stops if s.vp in keep], tally


def reach_coverage(run: PlanRun) -> OrderedStops:
    """Camera-grade, first the photos a set multi-cover needs; gap filling up to the target, then the
    stop order of `route_order` with its pruning."""
    params, st, sighting = run.params, run.structure, run.sighting
    pool, n_facets = sighting.pool, run.surface.n_facets
    stops = run.spiral.stops
    if sighting.min_views is None:
        covered = sighting.coverage_of(np.nonzero(pool.alive)[0])
    else:
        # the photos a set multi-cover needs, a little past the target (certification may drop some);
        # gap filling goes on from their views
        stops, covered = _preselect(stops, sighting, st.inspectable,
                                    min(1.0, params.coverage_target + SELECTION_MARGIN), run.books)
    deadline = time.perf_counter() + params.gap_fill_time_s
    gap_vps, gap_seen, _ = fill_gaps(covered, st.inspectable, params.coverage_target, sighting.vis,
                                     sighting.safety, params.view_distance, deadline)
    _insert_gap_viewpoints(stops, pool, gap_vps, gap_seen)
    if st.inspectable_share(covered_facets(covered)) < params.coverage_target and time.perf_counter() >= deadline:
        run.books.warnings.append(f"gap filling stopped at its time budget ({params.gap_fill_time_s:g} s)")
    ordered = ROUTE_ORDERS[params.route_order].improve(stops, lambda i: pool.seen[i], n_facets, sighting.safety,
                                                       views=sighting.views_book(),
                                                       fresh_order=sighting.min_views is not None)
    run.books.count("untangle_moves", ordered.untangle_moves)
    run.books.count("pruned_any_bypass", int(ordered.any_bypass))
    run.books.count("gap_fill_viewpoints", len(gap_vps))
    run.books.count("pruned", ordered.pruned)
    return ordered


def certify(run: PlanRun) -> Certified:
    """Every segment certified, detours where needed; viewpoints dropped as unreachable are replaced by
    gap filling once more, this time only where the route can reach."""
    params, st, sighting, books = run.params, run.structure, run.sighting, run.books
    pool, n_facets = sighting.pool, run.surface.n_facets
    detours = DetourPlanner(sighting.safety, run.surface.loaded.surface.bounds,
                            margin=params.view_distance + 2 * params.safe_distance)
    detours.deadline = time.perf_counter() + params.detour_time_s
    stops, dropped, n_detours = run.ordered.stops, [], 0
    for attempt in range(2):
        stops, dropped_now, n = finalize(stops, sighting.safety, detours)
        dropped += dropped_now
        n_detours += n
        if not dropped_now or attempt == 1:
            break
        covered = sighting.coverage_of([s.vp for s in stops if s.vp is not None])
        if st.inspectable_share(covered_facets(covered)) >= params.coverage_target:
            break
        deadline = time.perf_counter() + params.gap_fill_time_s / 2.0
        # the dropped ones were in pockets no detour joins: fill only where the route can reach
        gap_vps, gap_seen, _ = fill_gaps(covered, st.inspectable, params.coverage_target, sighting.vis,
                                         sighting.safety, params.view_distance, deadline, seed=1,
                                         reachable=detours.reachable_from(stops[0].point))
        _insert_gap_viewpoints(stops, pool, gap_vps, gap_seen)
        books.count("gap_fill_viewpoints", len(gap_vps))
    if detours.budget_exhausted:
        books.warnings.append(f"detour search stopped at its time budget ({params.detour_time_s:g} s): "
                              "viewpoints it could not reach in time were dropped")
    if dropped:
        books.warnings.append(f"{len(dropped)} viewpoints could not be reached safely and were dropped"
                              + _lost_with(dropped, stops, sighting, st.inspectable))
    moved, lost = books.counters.get("gimbal_moved", 0), books.counters.get("gimbal_dropped", 0)
    if moved or lost:
        books.warnings.append(f"{moved + lost} spiral viewpoints needed a gimbal pitch outside "
                              f"{params.gimbal_pitch_min_deg:g} to {params.gimbal_pitch_max_deg:g} degrees: {moved} were "
                              f"moved about their target to a pitch within the range, {lost} dropped (no safe position there)")
    books.count("detours", n_detours)
    books.count("unreachable_dropped", len(dropped))
    books.count("branch_retries", run.spiral.branch_retries)
    return Certified(stops, dropped, detours)


def _lost_with(dropped: list[int], stops: list[Stop], sighting: Sighting, inspectable: np.ndarray) -> str:
    """The inspectable facets that only the dropped viewpoints would have covered, in words (a plan whose
    coverage collapses because its viewpoints cannot be reached says so)."""
    covered = covered_facets(sighting.coverage_of([s.vp for s in stops if s.vp is not None]))
    would = np.zeros(len(covered), bool)
    for vp in dropped:
        would[sighting.pool.seen[vp]] = True
    lost = int((would & ~covered & inspectable).sum())
    if not lost:
        return ""
    return (f": {lost} inspectable facets ({lost / max(1, int(inspectable.sum())):.1%}) that they saw are not covered "
            "by the viewpoints flown")


def fly_sorties(run: PlanRun) -> Sorties:
    """Missions that fit the aircraft, each from and back to the take-off point."""
    params, stops = run.params, run.certified.stops
    # the transits' searches get a time budget of their own: the certification's, spent on a loaded
    # machine, would otherwise fail the plan for want of a transit that exists
    run.certified.detours.deadline = time.perf_counter() + params.detour_time_s
    takeoff = params.takeoff
    if takeoff is None and stops:
        takeoff = _default_takeoff(run)
    try:
        sorties = split_sorties([s.point for s in stops], [s.vp for s in stops], params,
                                make_connect(run.sighting.safety, run.certified.detours), takeoff=takeoff,
                                ground_z=run.surface.ground_z, ceiling=run.surface.world.ceiling)
    except PlanningFailed as exc:
        # a plan the aircraft cannot fly is no success: it fails, saying which limit and where
        raise PlanningFailed(f"no flyable sortie: {exc.message}", code="no_flyable_sortie",
                             details={"cause": exc.code, **exc.details}) from None
    return Sorties(sorties, takeoff)


def _default_takeoff(run: PlanRun) -> np.ndarray:
    """clear_takeoff below the first waypoint, where the route's air is (the point below may lie in a
    pocket the route does not join, e.g. the hollow of a cooling tower under the ceiling)."""
    return clear_takeoff(run.certified.stops[0].point, run.surface.ground_z, run.sighting.safety, run.params,
                         run.surface.loaded.surface.bounds, run.certified.joined_to_route())


def plan_document(run: PlanRun) -> Plan:
    """The plan: what is flown, with its stats recounted from it."""
    stops, surface, pool = run.certified.stops, run.surface, run.sighting.pool
    if not any(s.vp is not None for s in stops):
        raise PlanningFailed("no safe viewpoint sees the structure: reduce safe_distance or view_distance, or check "
                             "the mesh scale", code="no_viewpoints")
    order = [s.vp for s in stops if s.vp is not None]
    remap = {vp: i for i, vp in enumerate(order)}
    covered = pool.covered_by(order, surface.n_facets)
    camera_stats, facet_gsd = {}, None
    if run.sighting.min_views is not None:
        camera_stats, covered, facet_gsd = cam.camera_coverage(
            pool.vps.position[order], [pool.seen[i] for i in order], run.sighting.vis, run.sighting.min_views,
            run.structure.inspectable)
    route = Route(path=np.array([s.point for s in stops]),
                  path_viewpoints=[None if s.vp is None else remap[s.vp] for s in stops], dropped=run.certified.dropped)
    loaded = surface.loaded
    mesh_info = {"triangles": loaded.triangles, "watertight": loaded.watertight, "bodies": loaded.bodies,
                 "bounds": np.round(loaded.surface.bounds, 6).tolist(), "sha256": loaded.sha256}
    if loaded.filename:
        mesh_info["filename"] = loaded.filename
    takeoff = run.sorties.takeoff
    world_stats, world_warnings, world_extras = surface.world.report(
        run.sighting.vis, covered, run.structure.inspectable, surface.loaded.surface.area_faces, route.path,
        [t for s in run.sorties.sorties for t in (s.transit_in, s.transit_out)],
        unreachable_seen=[pool.seen[i] for i in run.certified.dropped])
    return Plan(params=run.params.effective(surface.voxel, surface.ground_z), mesh=mesh_info, skeleton=run.skeleton,
                viewpoints=pool.vps.take(order), route=route,
                plan_stats=_stats(run, covered, route, len(order), camera_stats, world_stats, world_warnings),
                facet_covered=covered, facet_gsd_mm=facet_gsd,
                extras={"sorties": sorties_json(run.sorties.sorties), **world_extras,
                        # the effective take-off point, so exports agree with the sorties (or stand without them)
                        "takeoff": None if takeoff is None else np.round(np.asarray(takeoff, float), 6).tolist()})


def _stats(run: PlanRun, covered: np.ndarray, route: Route, n_viewpoints: int, camera_stats: dict,
           world_stats: dict, world_warnings: list[str]) -> PlanStats:
    params, st, surface, books = run.params, run.structure, run.surface, run.books
    coverage_insp = st.inspectable_share(covered)
    n_inspectable = int(st.inspectable.sum())
    survey = _explain_shortfall(run, covered, coverage_insp) if coverage_insp < params.coverage_target else None
    if st.ground_facets.any():
        books.warnings.append(
            f"{int(st.ground_facets.sum())} facets rest on the ground (z = {surface.ground_z:g} m) or face it below "
            f"the lowest flyable altitude ({surface.ground_z + params.safe_distance:g} m): they cannot be seen "
            "from the air, and coverage_inspectable leaves them out")
    books.warnings += world_warnings
    areas = surface.loaded.surface.area_faces
    total_area = float(areas.sum())
    return PlanStats(
        coverage=float(covered.mean()),
        coverage_area=float(areas[covered].sum() / total_area) if total_area > 0 else 0.0,
        covered_facets=int(covered.sum()), facets=int(surface.n_facets), uncovered_facets=int((~covered).sum()),
        coverage_inspectable=coverage_insp, ground_facets=int(st.ground_facets.sum()),
        viewpoints=n_viewpoints, path_length=route.length,
        min_clearance=run.sighting.safety.min_clearance(route.path), coverage_first_pass=run.sighting.first_pass,
        sight_survey=survey,
        coverage_in_sight=None if survey is None else min(1.0, coverage_insp + survey["in_sight"] / max(1, n_inspectable)),
        densified=run.densified, skeleton_curves=len(run.skeleton.curves), voxel_size=surface.voxel,
        rays_cast=int(run.sighting.vis.rays_cast), **books.counters, **sorties_stats(run.sorties.sorties),
        **camera_stats, **world_stats, timings={}, warnings=books.warnings)


def _explain_shortfall(run: PlanRun, covered: np.ndarray, coverage_insp: float) -> dict:
    """The sight survey of the unseen inspectable facets, and a warning that says it in words."""
    params, st, sighting, surface = run.params, run.structure, run.sighting, run.surface
    unseen = ~covered & st.inspectable
    with run.books.timed("sight_survey"):
        # positions no route reaches do not count as in sight
        survey = sight_survey(np.nonzero(unseen)[0], sighting.vis, sighting.safety, params.view_distance,
                              reachable=run.certified.joined_to_route())
    message = (f"coverage of inspectable facets {coverage_insp:.4f} is below the target {params.coverage_target:g}: "
               f"{int(unseen.sum())} inspectable facets are unseen. "
               + survey_message(survey, params, coverage_insp, int(st.inspectable.sum())))
    # a facet is seen when all three corners are in one view: one whose corners cannot all lie within
    # max_range of a single point is never seen, however the viewpoints are placed
    V, F = surface.vertices, surface.faces
    too_big = int((longest_edges(V[F[unseen]]) > 2.0 * params.effective_max_range).sum())
    if too_big:
        message += (f"; {too_big} of them have an edge longer than twice max_range "
                    f"({params.effective_max_range:g} m), so no single view holds them: raise view_distance or "
                    "max_range, or subdivide the mesh")
    run.books.warnings.append(message)
    return survey

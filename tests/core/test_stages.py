"""Stages 2-7 on synthetic shapes: occupancy, skeleton, viewpoint equations, safety, visibility, route."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import planner_core
from planner_core import synthetic
from planner_core.occupancy import auto_voxel_size, build_occupancy
from planner_core.raycast import RayCaster
from planner_core.safety import SafetyModel
from planner_core.skeleton import extract_skeleton
from planner_core.viewpoints import resample, spiral_viewpoints, tangents, transported_basis
from planner_core.visibility import VisibilityModel
from tests.core.independent import FclClearance, clearance_violation


def _prep(mesh, view_distance=20.0):
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    caster = RayCaster(V, F)
    occ = build_occupancy(V, F, auto_voxel_size(mesh.extents), caster)
    return V, F, caster, occ, extract_skeleton(occ, view_distance)


@pytest.fixture(scope="module")
def t_shape():
    return _prep(synthetic.tower_two_arms())


def test_occupancy_volume_of_a_closed_tower():
    mesh = synthetic.tower(height=40, radius=3)
    V, F, caster, occ, _ = _prep(mesh)
    vol = occ.solid.sum() * occ.voxel ** 3
    assert mesh.volume * 0.95 < vol < mesh.volume * 1.6


def test_occupancy_fills_an_open_bottomed_tube():
    """A tube with no bottom (like eth_bigben): the lid at the lowest layer makes it solid."""
    tube = synthetic.tower(height=30, radius=4)
    keep = ~np.all(np.isclose(tube.triangles[:, :, 2], 0.0), axis=1)  # drop the bottom cap
    open_tube = trimesh.Trimesh(tube.vertices, tube.faces[keep])
    V, F, caster, occ, _ = _prep(open_tube)
    assert occ.occupied(np.array([[0.0, 0.0, 15.0], [0.0, 0.0, 1.0]])).all()
    assert not occ.occupied(np.array([[8.0, 0.0, 15.0]])).any()


def test_skeleton_of_a_tower_is_one_axial_curve():
    _, _, _, occ, sk = _prep(synthetic.tower(height=40, radius=3))
    assert len(sk.curves) == 1
    c = sk.curves[0]
    assert c[0][2] < 3.0 and c[-1][2] > 37.0           # bottom to top
    assert np.abs(c[:, :2]).max() < 1.5                 # near the axis


def test_skeleton_of_a_t_reaches_every_extremity(t_shape):
    _, _, _, occ, sk = t_shape
    deg = sk.node_degree()
    assert (deg >= 3).sum() == 1 and (deg == 1).sum() == 4
    tips = sk.nodes[deg == 1]
    for target in ([0, 0, 0], [0, 0, 40], [14, 0, 26], [-14, 0, 26]):
        assert np.linalg.norm(tips - target, axis=1).min() < 3.0, f"no skeleton end near {target}"
    assert sk.curves[sk.primary][0][2] < 2.0            # the primary curve starts lowest


def test_skeleton_of_a_wind_turbine_reaches_the_three_blade_tips():
    mesh = synthetic.wind_turbine(hub_height=80, blade_length=40)
    _, _, _, occ, sk = _prep(mesh)
    deg = sk.node_degree()
    tips = sk.nodes[deg == 1]
    hub = np.array([0.0, -4.5, 81.0])
    for k in range(3):
        a = np.radians(90 + 120 * k)
        tip = hub + np.array([np.cos(a), 0, np.sin(a)]) * 41.0
        assert np.linalg.norm(tips - tip, axis=1).min() < 4.0, f"blade {k} tip not reached"
    assert np.linalg.norm(tips - [0, 0, 0], axis=1).min() < 3.0


def test_resampling_and_tangents_follow_equations_1_to_6():
    curve = np.array([[0, 0, 0], [0, 0, 10.0], [0, 0, 15.0]])
    q, k = resample(curve, 2.0)
    assert len(q) == int(np.floor(15.0 / 2.0)) + 1       # eq. 3
    assert np.allclose(q[:, 2], np.arange(8) * 2.0)      # eq. 4
    t = tangents(q)
    assert np.allclose(t, [0, 0, 1])
    bent = np.array([[0, 0, 0], [0, 0, 10.0], [10.0, 0, 20.0]])
    qb, _ = resample(bent, 1.0)
    tb = tangents(qb)
    u, v = transported_basis(tb)
    assert np.allclose(np.einsum("ij,ij->i", u, tb), 0, atol=1e-9)
    assert np.allclose(np.linalg.norm(u, axis=1), 1) and np.allclose(np.linalg.norm(v, axis=1), 1)
    # parallel transport: u turns smoothly, never flips between samples
    assert (np.einsum("ij,ij->i", u[1:], u[:-1]) > 0.8).all()


def test_viewpoints_are_d_view_out_along_the_rotating_ray(t_shape):
    V, F, caster, occ, sk = t_shape
    vps = spiral_viewpoints(sk, caster, occ, 20.0, 2.0, 40.0, 0.0)
    assert np.allclose(np.linalg.norm(vps.position - vps.target, axis=1), 20.0)         # eq. 9
    assert np.allclose((vps.target - vps.position) / 20.0, vps.direction, atol=1e-9)    # eq. 10
    prim = vps.take(np.nonzero(vps.curve == sk.primary)[0])
    assert set(np.unique(prim.side)) == {1}                                 # primary: one spiral
    branch = vps.take(np.nonzero(vps.curve != sk.primary)[0])
    assert set(np.unique(branch.side)) == {-1, 1}                           # branches: double spiral
    # the ray angle advances by d_angle per sample: consecutive primary rays 40 degrees apart
    r = -prim.direction[np.argsort(prim.sample)]
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", r[1:], r[:-1]), -1, 1)))
    assert np.median(ang) == pytest.approx(40.0, abs=2.0)


@pytest.fixture(scope="module")
def tower_clearance():
    """A 40 m tower, its occupancy, a SafetyModel with a 2 m safe distance and the fcl reference."""
    mesh = synthetic.tower(height=40, radius=3)
    V, F, caster, occ, _ = _prep(mesh)
    return occ, SafetyModel(V, F, occ, safe_distance=2.0, ground_z=0.0), FclClearance(mesh)


def test_clearance_matches_fcl_and_segments_are_certified(tower_clearance):
    occ, safety, ref = tower_clearance
    rng = np.random.default_rng(3)
    pts = rng.uniform([-12, -12, 3], [12, 12, 45], size=(40, 3))
    pts = pts[~occ.occupied(pts)]
    ours = safety.distance(pts, cap=50.0)
    theirs = np.array([ref.point_distance(p) for p in pts])
    assert np.allclose(ours, theirs, atol=1e-3)
    through = safety.segments_clear(np.array([[-10.0, 0, 20]]), np.array([[10.0, 0, 20]]))
    grazing = safety.segments_clear(np.array([[-10.0, 4.5, 20]]), np.array([[10.0, 4.5, 20]]))  # 1.5 m off
    clear = safety.segments_clear(np.array([[-10.0, 6.0, 20]]), np.array([[10.0, 6.0, 20]]))    # 3 m off
    below = safety.segments_clear(np.array([[-10.0, 9.0, 1.0]]), np.array([[10.0, 9.0, 1.0]]))  # under 2 m
    assert not through[0] and not grazing[0] and clear[0] and not below[0]


def test_voxel_bound_never_exceeds_the_fcl_clearance_near_large_facets():
    """The voxel distance bound (which certifies segments and the detour grid without exact queries) is
    a lower bound everywhere, also beside big, slanted triangles whose lattice samples are sparse."""
    box = trimesh.creation.box(extents=[6.0, 9.0, 14.0])
    box.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1.0, 0.7, 0.2]))
    box.apply_translation([0, 0, 10.0])
    V, F, caster, occ, _ = _prep(box)
    safety = SafetyModel(V, F, occ, safe_distance=1.0, ground_z=float(box.bounds[0][2]))
    ref = FclClearance(box)
    rng = np.random.default_rng(11)
    pts = rng.uniform(box.bounds[0] - 4.0, box.bounds[1] + 4.0, size=(3000, 3))
    pts = pts[~box.contains(pts)]
    bound = safety.lower_bound(pts)
    exact = np.array([ref.point_distance(p) for p in pts])
    assert (bound <= exact + 1e-6).all(), f"bound exceeds the clearance by {np.max(bound - exact):.3f} m"
    assert (bound > 0).mean() > 0.5    # and it is not vacuous


def test_piece_bound_is_a_lower_bound_and_min_clearance_of_an_orbit_is_cheap(tower_clearance):
    """SafetyModel.piece_bound never exceeds the true clearance along a piece (fcl, densely sampled),
    and a polygonal orbit at constant clearance is measured to tol without bisecting to tol (the
    1-Lipschitz bound alone needed ~150k exact queries on such a path)."""
    occ, safety, ref = tower_clearance
    rng = np.random.default_rng(7)
    a = rng.uniform([-15, -15, 3], [15, 15, 45], size=(60, 3))
    b = a + rng.normal(size=(60, 3)) * rng.uniform(0.5, 12.0, size=(60, 1))
    keep = ~occ.occupied(a) & ~occ.occupied(b)
    a, b = a[keep], b[keep]
    da, db = safety.distance(a, 50.0), safety.distance(b, 50.0)
    bound = safety.piece_bound(da, db, np.linalg.norm(b - a, axis=1))
    for p, q, lb in zip(a, b, bound):
        true = min(ref.point_distance(p + (q - p) * t) for t in np.linspace(0.0, 1.0, 201))
        assert lb <= true + 1e-6, f"bound {lb:.4f} above the clearance {true:.4f} of {p} -> {q}"
    # a wall at constant clearance: second order in h, not first
    assert safety.piece_bound(np.array([6.0]), np.array([6.0]), np.array([2.0]))[0] == pytest.approx(np.sqrt(35.0))
    assert safety.piece_bound(np.array([1.0]), np.array([1.0]), np.array([3.0]))[0] == pytest.approx(-0.5)
    # a 24-gon orbit 9 m from the axis, 8 layers
    ang = np.linspace(0.0, 2 * np.pi, 25)
    path = np.vstack([np.column_stack([9 * np.cos(ang), 9 * np.sin(ang), np.full(25, z)]) for z in range(4, 44, 5)])
    safety.queries = 0
    got = safety.min_clearance(path)
    expect = ref.path_min_distance(path, 0.02)
    assert got == pytest.approx(expect, abs=3e-3)
    assert safety.queries < 20_000


def test_visibility_sees_the_near_face_not_the_far_one():
    box = synthetic.box_building(width=20, depth=12, height=30)
    V, F = np.asarray(box.vertices), np.asarray(box.faces)
    vis = VisibilityModel(V, F, RayCaster(V, F), fov_deg=120, max_range=40)
    seen = vis.visible_facets(np.array([[0.0, -26.0, 15.0]]), np.array([[0.0, 1.0, 0.0]]))[0]
    centres = box.triangles_center[seen]
    assert len(seen) > 0
    assert np.allclose(centres[:, 1], -6.0)               # only the face at y = -6 m
    assert not np.any(np.isclose(box.triangles_center[:, 1], 6.0)[seen])


def _arc_position(curve, points) -> tuple[np.ndarray, float]:
    """Arc length from the curve's start of each point's nearest point on the polyline, and its length."""
    curve, p = np.asarray(curve, float), np.asarray(points, float)
    a, ab = curve[:-1], np.diff(curve, axis=0)
    seg = np.linalg.norm(ab, axis=1)
    t = np.clip(np.einsum("pkj,kj->pk", p[:, None] - a[None], ab) / np.maximum(seg ** 2, 1e-12), 0.0, 1.0)
    k = np.linalg.norm(p[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).argmin(axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])[k] + t[np.arange(len(p)), k] * seg[k], float(seg.sum())


def _assert_out_and_back(curve, sides, targets, step):
    """A branch's viewpoints in flight order (their spiral side and the skeleton point they look at): out
    along one spiral from the branch node toward the tip, then back along the other spiral."""
    sides = [int(x) for x in sides]
    arc, length = _arc_position(curve, targets)
    turns = np.nonzero(np.diff(sides))[0]
    assert set(sides) == {-1, 1} and len(turns) == 1, f"not one spiral out and the other back: sides {sides}"
    out, back = arc[:turns[0] + 1], arc[turns[0] + 1:]
    shown = (np.round(out, 1).tolist(), np.round(back, 1).tolist())
    assert out[-1] - out[0] > length / 2 and back[0] - back[-1] > length / 2, f"not out and back: {shown}"
    assert np.all(np.diff(out) > -step / 4) and np.all(np.diff(back) < step / 4), f"a leg turns round: {shown}"


def test_t_shape_route_flies_branches_out_and_back(t_shape):
    """The paper's bidirectional spiral: the trunk is one spiral up to the branch node; each branch (the
    two arms and the top) is flown out along one of its spirals and back along the other. Checked on the
    route builder with every viewpoint of the T, and on a planned route in the paper's order."""
    from planner_core.route import RouteBuilder
    V, F, caster, occ, sk = t_shape
    vps = spiral_viewpoints(sk, caster, occ, 20.0, 2.0, 40.0, 0.0)
    safety = SafetyModel(V, F, occ, safe_distance=2.0, ground_z=0.0)
    stops = RouteBuilder(sk, safety, 20.0).assemble(lambda: (vps, np.ones(len(vps), bool)))
    flown = [s.vp for s in stops if s.vp is not None]
    assert sorted(flown) == list(range(len(vps)))
    branches = [c for c in range(len(sk.curves)) if c != sk.primary]
    assert len(branches) == 3
    for c in branches:
        mine = [i for i in flown if vps.curve[i] == c]
        _assert_out_and_back(sk.curves[c], vps.side[mine], vps.target[mine], 2.0)
    trunk = [i for i in flown if vps.curve[i] == sk.primary]
    assert flown[:len(trunk)] == trunk and np.all(np.diff(_arc_position(sk.curves[sk.primary], vps.target[trunk])[0]) > 0)

    # planned: small views so that pruning leaves most of each spiral
    mesh = synthetic.tower_two_arms()
    plan = planner_core.plan(mesh, {"route_order": "spiral", "view_distance": 8.0, "fov_deg": 40.0})
    doc = plan.to_json()
    order = [v for v in plan.route.path_viewpoints if v is not None]
    primary = doc["skeleton"]["primary"]
    assert doc["viewpoints"][order[0]]["curve"] == primary   # the flight starts on the primary spiral
    pv = plan.viewpoints
    for c, curve in enumerate(doc["skeleton"]["curves"]):
        if c != primary:
            mine = [i for i in order if pv.curve[i] == c]    # gap-filling viewpoints belong to no curve
            _assert_out_and_back(curve, pv.side[mine], pv.target[mine], doc["params"]["curve_step"])
    why = clearance_violation(FclClearance(mesh), np.asarray(doc["path"]), doc["params"]["safe_distance"],
                              doc["params"]["ground_z"])
    assert why is None, why


# the stages in the order the pipeline runs them (planner_core.pipeline's docstring, the README), as
# progress names them; the route is joined before the coverage stage and certified after it
PIPELINE_ORDER = ("load", "occupancy", "skeleton", "viewpoints", "visibility", "coverage", "route", "stats")


def test_progress_is_monotonic_and_ends_at_one():
    """Progress only goes forward and ends at 1.0 with the last stage; each stage's last report (where it
    ends) comes in the pipeline's order and later than the stage before it, so a stage whose end is out of
    order cannot hide behind a progress that merely stands still."""
    seen = []
    planner_core.plan(synthetic.tower(), progress=lambda stage, f: seen.append((stage, f)))
    fractions = [f for _, f in seen]
    assert all(0.0 <= f <= 1.0 for f in fractions), fractions
    assert fractions == sorted(fractions), seen
    assert seen[-1] == (PIPELINE_ORDER[-1], 1.0), seen
    end = {stage: k for k, (stage, _) in enumerate(seen)}   # the index of each stage's last report
    known = [stage for stage in sorted(end, key=end.get) if stage in PIPELINE_ORDER]
    assert known == list(PIPELINE_ORDER), f"stages end in the order {known}: {seen}"
    at_end = [seen[k][1] for k in sorted(end.values())]
    assert all(a < b for a, b in zip(at_end, at_end[1:])), f"a stage ends no later than the one before: {seen}"


def test_bad_parameters_raise_input_errors():
    from planner_core.errors import InputError
    for bad in ({"fov_deg": 180}, {"angle_step_deg": 0}, {"coverage_target": 1.5}, {"view_distance": -1},
                {"safe_distance": 30}, {"nonsense": 1}):
        with pytest.raises(InputError) as err:
            planner_core.plan(synthetic.tower(), bad)
        assert err.value.code == "invalid_params"
        assert err.value.details["errors"][0]["field"]


def test_a_coarse_box_of_twelve_facets_is_planned_covered_and_flown_from_beside_it():
    """Big facets, each seen whole from few places, and a first viewpoint that may lie above the roof:
    the default take-off point must then move out from under the structure."""
    box = trimesh.creation.box(extents=[4.0, 4.0, 12.0]).apply_translation([0, 0, 6.0])
    plan = planner_core.plan(box, {"view_distance": 10.0, "safe_distance": 1.0, "curve_step": 1.0})
    assert plan.stats["coverage_inspectable"] >= 0.95
    assert plan.stats["sorties"] >= 1
    takeoff = np.asarray(plan.extras["sorties"][0]["transit_in"][0])
    assert takeoff[2] == pytest.approx(0.0)
    assert np.abs(takeoff[:2]).max() > 2.0 + 1.0, "take-off point under or against the box"
    # the document keeps the choice, for the exports too
    assert plan.to_json()["takeoff"] == pytest.approx(takeoff.tolist())


def test_facets_too_large_for_one_view_are_named_in_the_warning():
    """A 40 m box face split in two triangles cannot fit in a 9 m range: the warning says what to change."""
    box = trimesh.creation.box(extents=[4.0, 4.0, 40.0]).apply_translation([0, 0, 20.0])
    plan = planner_core.plan(box, {"view_distance": 6.0, "safe_distance": 1.0, "curve_step": 1.0})
    warning = next(w for w in plan.stats["warnings"] if w.startswith("coverage of inspectable facets"))
    assert "8 of them have an edge longer than twice max_range" in warning
    assert "raise view_distance or max_range, or subdivide the mesh" in warning


def _open_thick_tube(height=60.0, r_in=26.0, r_out=29.0, legs=24):
    """A thick-walled open tube (no top, no bottom) standing on thin legs around its rim, like a
    cooling tower on V-legs."""
    wall = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=height - 8.0, sections=64)
    wall.apply_translation([0, 0, 8.0 + (height - 8.0) / 2])
    parts = [wall]
    for k in range(legs):
        a = 2 * np.pi * k / legs
        p = np.array([np.cos(a), np.sin(a), 0.0]) * (r_in + r_out) / 2
        parts.append(trimesh.creation.cylinder(radius=0.6, segment=[p, p + [0, 0, 8.5]], sections=8))
    return trimesh.util.concatenate(parts)


def test_skeleton_of_an_open_tube_on_legs_is_its_axis_and_it_gets_an_inner_spiral():
    from planner_core.viewpoints import INNER
    mesh = _open_thick_tube()
    V, F, caster, occ, sk = _prep(mesh)
    assert len(sk.curves) == 1
    c = sk.curves[0]
    assert c[0][2] < 2.0 and c[-1][2] > 58.0            # ground to rim, through the legs
    assert np.abs(c[:, :2]).max() < 2.0                 # on the axis, not in the wall
    vps = spiral_viewpoints(sk, caster, occ, 20.0, 2.0, 40.0, 0.0)
    inner = vps.side == INNER
    assert inner.sum() > 10 and (~inner).sum() > 10
    # inner viewpoints sit inside the hollow looking outward at the inner wall, outer ones outside
    r_in = np.linalg.norm(vps.position[inner][:, :2], axis=1)
    r_out = np.linalg.norm(vps.position[~inner][:, :2], axis=1)
    assert r_in.max() < 26.0 and r_out.min() > 29.0
    assert np.all(np.einsum("ij,ij->i", vps.direction[inner][:, :2], vps.position[inner][:, :2]) > 0)


def test_untangle_shortens_a_scrambled_orbit_with_certified_edges_only(tower_clearance):
    """Twelve stops on a 10 m orbit of the tower, in an order whose chords cross the tower: 2-opt
    must give a shorter route, the same stops, the same first and last, and only edges that keep
    the safe distance by an independent fcl check (the chords through the tower are never taken)."""
    from planner_core.route import Stop, untangle
    occ, safety, ref = tower_clearance
    ang = np.radians(np.arange(12) * 30.0)
    ring = np.column_stack([10 * np.cos(ang), 10 * np.sin(ang), np.full(12, 20.0)])
    scrambled = [0, 6, 1, 7, 2, 8, 3, 9, 4, 10, 5, 11]
    stops = [Stop(k, ring[k]) for k in scrambled]

    def length(st):
        p = np.array([s.point for s in st])
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    out, moves = untangle(stops, safety)
    assert moves > 0 and length(out) < 0.7 * length(stops)
    assert sorted(s.vp for s in out) == list(range(12))
    assert out[0].vp == stops[0].vp and out[-1].vp == stops[-1].vp
    before = {frozenset((a.vp, b.vp)) for a, b in zip(stops, stops[1:])}
    for a, b in zip(out, out[1:]):
        if frozenset((a.vp, b.vp)) in before:
            continue   # kept from the input: untangle only vouches for the edges it makes
        t = np.linspace(0.0, 1.0, 200)[:, None]
        samples = a.point + t * (b.point - a.point)
        assert min(ref.point_distance(p) for p in samples) >= safety.safe_distance - 1e-3


def test_pruning_keeps_a_redundant_stop_whose_bypass_crosses_the_tower_unless_told(tower_clearance):
    """Stops a, j, b around the tower, j's facets all seen by a and b. The bypass a -> b passes through
    the tower (fcl says so): the default pruning keeps j, any_bypass drops it (its detour is left to
    the route's finalize). A stop whose bypass is clear goes either way."""
    from planner_core.route import Stop, prune_route
    occ, safety, ref = tower_clearance
    a, j, b = np.array([10.0, 0, 20]), np.array([0, 10.0, 20]), np.array([-10.0, 0, 20])
    assert ref.segment_collides(a, b, safety.safe_distance)
    seen = {0: np.array([1, 2]), 1: np.array([2]), 2: np.array([3])}
    stops = [Stop(0, a), Stop(1, j), Stop(2, b)]
    kept, removed = prune_route(stops, seen.__getitem__, 4, safety)
    assert [s.vp for s in kept] == [0, 1, 2] and removed == 0
    kept, removed = prune_route(stops, seen.__getitem__, 4, safety, any_bypass=True)
    assert [s.vp for s in kept] == [0, 2] and removed == 1
    # the same redundant stop beside a clear bypass goes by default too
    a2, j2, b2 = np.array([10.0, 0, 20]), np.array([12.0, 3.0, 20]), np.array([10.0, 6.0, 20])
    assert not ref.segment_collides(a2, b2, safety.safe_distance)
    kept, removed = prune_route([Stop(0, a2), Stop(1, j2), Stop(2, b2)], seen.__getitem__, 4, safety)
    assert [s.vp for s in kept] == [0, 2] and removed == 1


def test_unsafe_branch_entry_turns_the_start_angle_by_10_degrees_until_safe(tower_clearance):
    """Paper 3.3.2: a branch whose first viewpoint cannot be reached straight from where the route is
    gets its theta_start turned by 10 degrees and its viewpoints regenerated, until the entry segment
    is safe. Here the branch's spiral starts behind the tower (the entry chord crosses it, by fcl);
    each turn moves it 10 degrees round, and the route takes the first turn whose entry is clear."""
    from planner_core.route import RETRY_STEP_DEG, RouteBuilder
    from planner_core.types import Skeleton, Viewpoints
    occ, safety, ref = tower_clearance
    here = np.array([8.0, 0.0, 20.0])
    sk = Skeleton(curves=[np.array([[0, 0, 20.0], [0, 0, 30.0]])], nodes=np.array([[0, 0, 20.0], [0, 0, 30.0]]),
                  curve_nodes=np.array([[0, 1]]))
    state = {"offset": 0.0, "calls": []}

    def pool():
        # five viewpoints on a 8 m ring, the first at 180 + offset degrees (opposite `here`)
        ang = np.radians(180.0 + state["offset"] + 40.0 * np.arange(5))
        pos = np.column_stack([8 * np.cos(ang), 8 * np.sin(ang), np.linspace(20, 28, 5)])
        vps = Viewpoints(pos, -pos / np.linalg.norm(pos, axis=1, keepdims=True), np.zeros((5, 3)),
                         np.zeros(5, int), np.arange(5, dtype=float), np.ones(5, int))
        return vps, np.ones(5, bool)

    def regenerate(c, offset_deg):
        state["calls"].append(offset_deg)
        state["offset"] = offset_deg
        return True

    builder = RouteBuilder(sk, safety, 20.0, regenerate=regenerate)
    out, back = builder._enter(0, [type("S", (), {"point": here})()], pool)
    calls = state["calls"]
    assert calls and calls == [RETRY_STEP_DEG * (k + 1) for k in range(len(calls))]
    assert out[0] == 0   # one spiral (side +1): entered at its first viewpoint
    entry = pool()[0].position[0]
    assert not ref.segment_collides(here, entry, safety.safe_distance)
    # the start before the last turn still crossed the tower
    state["offset"] = calls[-2] if len(calls) > 1 else 0.0
    assert ref.segment_collides(here, pool()[0].position[0], safety.safe_distance)
    assert builder.retries[0] == calls[-1]


def test_relocation_puts_a_misplaced_stop_back_between_its_neighbours(tower_clearance):
    """Or-opt after 2-opt: stops along a line 50 m from the tower, one of them (7) flown out of turn;
    one relocation round puts it between 6 and 8, with certified edges only."""
    from planner_core.route import Stop, untangle
    from planner_core.route.local_search import _relocate_round
    from scipy.spatial import cKDTree
    occ, safety, ref = tower_clearance
    pts = np.column_stack([np.arange(10) * 3.0, np.full(10, 50.0), np.full(10, 20.0)])
    order = np.array([0, 1, 2, 7, 3, 4, 5, 6, 8, 9])
    pos = np.empty(10, np.int64)
    pos[order] = np.arange(10)
    known, safe = np.zeros((10, 10), bool), np.zeros((10, 10), bool)

    def certify(a, b):
        ok = safety.segments_clear(pts[a], pts[b])
        known[a, b] = known[b, a] = True
        safe[a, b] = safe[b, a] = ok

    _, nbr = cKDTree(pts).query(pts, k=5)
    seg = np.linalg.norm(np.diff(pts[order], axis=0), axis=1)
    tried, made = _relocate_round(order, pos, pts, nbr[:, 1:], seg, known, safe, certify)
    assert tried and made == 1
    assert order.tolist() == list(range(10)) and (pos[order] == np.arange(10)).all()
    out, _ = untangle([Stop(k, pts[k]) for k in [0, 1, 2, 7, 3, 4, 5, 6, 8, 9]], safety)
    assert [s.vp for s in out] == list(range(10))


def test_back_facing_vertices_are_spared_rays_without_changing_what_is_seen():
    """On a closed mesh (two spheres, one wound inside out) the outward normals come from each body's
    signed volume, and visibility with them casts fewer rays but sees exactly the same facets from
    viewpoints around; an open mesh gets no normals (every vertex in the cone is cast)."""
    from planner_core.raycast import RayCaster
    from planner_core.visibility import VisibilityModel, closed_outward_normals
    a = trimesh.creation.icosphere(subdivisions=4, radius=5.0)
    b = trimesh.creation.icosphere(subdivisions=4, radius=3.0).apply_translation([14.0, 0, 0])
    b.invert()
    mesh = trimesh.util.concatenate([a, b])
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    centre = np.where((V[F[:, 0], 0] > 9.0)[:, None], [14.0, 0, 0], 0.0)
    radial = V[F].mean(axis=1) - centre
    n = closed_outward_normals(V, F, radial, watertight=True, winding_consistent=True)
    assert n is not None and np.all(np.einsum("ij,ij->i", n, radial) > 0)
    assert closed_outward_normals(V, F, radial, watertight=False, winding_consistent=True) is None
    assert closed_outward_normals(V, F, -radial, watertight=True, winding_consistent=True) is None
    # where the occupancy's judgement disagrees with the winding, the facet gets no normal (always cast)
    misjudged = radial.copy()
    misjudged[:50] *= -1
    m = closed_outward_normals(V, F, misjudged, watertight=True, winding_consistent=True)
    assert np.all(m[:50] == 0) and np.allclose(m[50:], n[50:])

    caster = RayCaster(V, F)
    culled = VisibilityModel(V, F, caster, 120.0, 40.0, outward_normals=n)
    plain = VisibilityModel(V, F, caster, 120.0, 40.0)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(40, 3))
    pos = d / np.linalg.norm(d, axis=1, keepdims=True) * 18.0 + [7.0, 0, 0]
    look = [7.0, 0, 0] - pos
    look /= np.linalg.norm(look, axis=1, keepdims=True)
    for x, y in zip(culled.visible_facets(pos, look), plain.visible_facets(pos, look)):
        assert np.array_equal(x, y)
    assert culled.rays_cast < 0.75 * plain.rays_cast


def test_certification_keeps_open_air_stops_past_a_run_of_cut_off_ones():
    """Stops around a box with a closed cavity, every other stretch of three inside the cavity (a cooling
    tower's hollow under a ceiling): the inner ones are dropped, every outer one is flown (they once went
    too, each taken for the stop cut off). Checked by geometry and by fcl, not the planner."""
    from planner_core.route import DetourPlanner, Stop, finalize

    outer = trimesh.creation.box(extents=[20.0, 20.0, 20.0])
    cavity = trimesh.creation.box(extents=[12.0, 12.0, 12.0])
    cavity.invert()
    mesh = trimesh.util.concatenate([outer, cavity])
    mesh.apply_translation([0.0, 0.0, 10.0])
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    caster = RayCaster(V, F)
    occ = build_occupancy(V, F, auto_voxel_size(mesh.extents), caster)
    safety = SafetyModel(V, F, occ, 1.0, 0.0)
    stops, inside = [], []
    for k in range(12):
        a = 2 * np.pi * k / 12
        stops.append(Stop(len(stops), np.array([16 * np.cos(a), 16 * np.sin(a), 10.0])))
        inside.append(False)
        for m in range(3):
            stops.append(Stop(len(stops), np.array([3.0 * np.cos(a + m), 3.0 * np.sin(a + m), 8.0 + 2 * m])))
            inside.append(True)
    detours = DetourPlanner(safety, mesh.bounds, margin=8.0)
    kept, dropped, _ = finalize(stops, safety, detours)
    flown = {s.vp for s in kept if s.vp is not None}
    assert flown == {i for i, ins in enumerate(inside) if not ins}
    assert set(dropped) == {i for i, ins in enumerate(inside) if ins}
    path = np.array([s.point for s in kept])
    assert np.all(np.abs(path[:, :2]).max(axis=1) > 10.0)        # nothing flown inside the box
    assert clearance_violation(FclClearance(mesh), path, 1.0, 0.0) is None


def test_pruning_heap_walk_gives_what_heapq_nsmallest_gives():
    import heapq

    from planner_core.route.prune import _heap_smallest

    rng = np.random.default_rng(3)
    for _ in range(200):
        heap = [(float(rng.choice([rng.random(), 0.5])), int(rng.integers(0, 3)), int(j)) for j in range(rng.integers(0, 300))]
        heapq.heapify(heap)
        k = int(rng.integers(0, 40))
        assert _heap_smallest(heap, k) == heapq.nsmallest(k, heap)

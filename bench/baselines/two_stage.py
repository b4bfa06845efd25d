"""Baseline 2: the conventional two-stage planner (viewpoint set cover, then a TSP tour).

1. Candidates: points sampled uniformly over the surface area (seeded), each offset view_distance
   out along its facet's outward normal, looking back at the point. A candidate the SafetyModel
   rejects is retried at 0.6 and 0.3 view_distance (as planner_core's gap filling does), else
   dropped (counted). As many candidates as facets (the classic one-viewpoint-per-facet sampling),
   and at least `oversample` per image footprint of surface area, so every surface point is seen by
   many; at least 300 and at most `max_candidates` (the time budget of this stage).
2. Viewpoint selection: lazy greedy set cover of the inspectable facets (the same facets our
   planner's coverage_target counts) until coverage_target, or until no candidate adds a facet.
3. Order: an open TSP path over Euclidean distances by an established solver (elkai's LKH-3, in the
   dev extra; OR-Tools' routing solver with guided local search also works, solver="ortools", but is
   not installed and was not measured), then every consecutive pair is
   connected collision-free (segments_clear, else DetourPlanner.find, its length counted, else the
   viewpoint is dropped as unreachable and counted), as for our planner.
"""

from __future__ import annotations

import heapq
import math
import time

import numpy as np
import trimesh

from planner_core.load import LoadedMesh
from planner_core.params import PlanParams

from .common import Result, build_models, fly
from .structure_scan import camera_footprint


def candidates(m, n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    p = m.areas / m.areas.sum()
    face = rng.choice(len(m.F), size=n, p=p)
    # uniform point in each chosen triangle
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    tri = m.V[m.F[face]]
    point = tri[:, 0] + (tri[:, 1] - tri[:, 0]) * u[:, None] + (tri[:, 2] - tri[:, 0]) * v[:, None]
    normal = m.normals[face]
    d = m.params.view_distance
    pos = np.full((n, 3), np.nan)
    todo = np.arange(n)
    for dist in (d, 0.6 * d, 0.3 * d):
        if dist <= m.params.safe_distance or len(todo) == 0:
            continue
        trial = point[todo] + normal[todo] * dist
        ok = m.safety.points_ok(trial)
        pos[todo[ok]] = trial[ok]
        todo = todo[~ok]
    keep = np.isfinite(pos[:, 0])
    direction = point[keep] - pos[keep]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return pos[keep], direction, int((~keep).sum())


def greedy_cover(seen: list[np.ndarray], eligible: np.ndarray, target: float, deadline: float) -> list[int]:
    """Lazy greedy set cover (gains only shrink: a stale heap top is re-scored before it is taken)."""
    covered = np.zeros(len(eligible), bool)
    need = target * max(1, int(eligible.sum()))
    heap = [(-int(eligible[s].sum()), i) for i, s in enumerate(seen)]
    heapq.heapify(heap)
    chosen: list[int] = []
    n_cov = 0
    while heap and n_cov < need and time.perf_counter() < deadline:
        neg, i = heapq.heappop(heap)
        s = seen[i]
        gain = int((eligible[s] & ~covered[s]).sum())
        if gain <= 0:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, i))
            continue
        chosen.append(i)
        covered[s] = True
        n_cov += gain
    return chosen


def tsp_open_path(points: np.ndarray, time_budget_s: float, solver: str = "elkai") -> list[int]:
    """Shortest open path visiting every point (a dummy node at distance 0 from all closes the tour)."""
    n = len(points)
    if n <= 2:
        return list(range(n))
    D = np.linalg.norm(points[:, None] - points[None], axis=2)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = D
    M = np.round(M * 1000.0).astype(np.int64)   # millimetres: both solvers take integer costs
    if solver == "elkai":
        import elkai
        # LKH runs (each a full LKH trial set, ~2e-5 n^2 s here: 1.9 s at 300 points): as many as
        # fit the time budget, 1 to 10
        runs = int(np.clip(time_budget_s / (2e-5 * (n + 1) ** 2), 1, 10))
        tour = elkai.DistanceMatrix(M.tolist()).solve_tsp(runs=runs)
        tour = [int(t) for t in tour]
        if len(tour) > n + 1 and tour[0] == tour[-1]:
            tour = tour[:-1]
    elif solver == "ortools":
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2
        man = pywrapcp.RoutingIndexManager(n + 1, 1, n)
        routing = pywrapcp.RoutingModel(man)
        cb = routing.RegisterTransitCallback(lambda i, j: int(M[man.IndexToNode(i), man.IndexToNode(j)]))
        routing.SetArcCostEvaluatorOfAllVehicles(cb)
        sp = pywrapcp.DefaultRoutingSearchParameters()
        sp.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
        sp.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        sp.time_limit.FromMilliseconds(int(max(1.0, time_budget_s) * 1000))
        sol = routing.SolveWithParameters(sp)
        i = routing.Start(0)
        tour = []
        while not routing.IsEnd(i):
            tour.append(man.IndexToNode(i))
            i = sol.Value(routing.NextVar(i))
    else:
        raise ValueError(solver)
    k = tour.index(n)
    return [t for t in tour[k + 1:] + tour[:k] if t != n]


def plan_two_stage(loaded: LoadedMesh, params: PlanParams, oversample: float = 30.0, max_candidates: int = 5000,
                   cover_time_s: float = 30.0, tsp_time_s: float = 20.0, solver: str = "elkai", seed: int = 0) -> Result:
    started = time.perf_counter()
    m = build_models(loaded, params)
    t0 = time.perf_counter()
    footprint = camera_footprint(params) ** 2
    n_cand = int(np.clip(max(m.n_facets, math.ceil(oversample * m.areas.sum() / footprint)), 300, max_candidates))
    pos, dirs, unsafe = candidates(m, n_cand, seed)
    seen = m.vis.visible_facets(pos, dirs)
    t1 = time.perf_counter()
    chosen = greedy_cover(seen, m.inspectable, params.coverage_target, time.perf_counter() + cover_time_s)
    t2 = time.perf_counter()
    order = [chosen[i] for i in tsp_open_path(pos[chosen], tsp_time_s, solver)]
    t3 = time.perf_counter()
    counters = {"candidates": n_cand, "unsafe_dropped": unsafe, "solver": solver,
                "stages_s": {"candidates_visibility": round(t1 - t0, 3), "set_cover": round(t2 - t1, 3),
                             "tsp": round(t3 - t2, 3)}}
    res = fly("two_stage", m, pos[order], dirs[order], [seen[i] for i in order], None, started, counters)
    res.stats["stages_s"]["connect_stats"] = round(time.perf_counter() - t3, 3)
    return res

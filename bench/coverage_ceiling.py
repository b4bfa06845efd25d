"""The attainable coverage ceiling: for every inspectable facet a plan leaves unseen, search densely
for any safe viewpoint that sees it under the planner's own rules (SafetyModel.points_ok, the
VisibilityModel's cone, range and all-three-vertices occlusion test).

Candidate positions: a Fibonacci sphere of directions out of the facet centre, each ray cast to its
first hit (beyond it the centre is hidden), and positions along the free part of the ray from
safe_distance to max_range; the camera aims at the facet centre. A facet found here is attainable;
one not found is, to this search's resolution, out of every safe line of sight.

    .venv/bin/python -m bench.coverage_ceiling cgal_man.stl [--directions 2000] [--distances 12]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import planner_core
from bench.baselines.common import build_models
from planner_core.coverage import fibonacci_sphere
from planner_core.load import load_mesh
from planner_core.pipeline import parse_params
from tests.conftest import MESHES
from tests.core.test_integration_meshes import CASES, SYNTHETIC


def models(source, params):
    """The planner's safety and visibility models for this mesh, built as the pipeline builds them."""
    params = parse_params(params)
    loaded = load_mesh(source, params)
    m = build_models(loaded, params)
    return loaded, params, m.V, m.F, m.caster, m.safety, m.vis, m.inspectable


def search_facet(f, V, F, caster, safety, vis, dirs, fractions):
    """A safe viewpoint (position, direction) that sees facet f, or None, and why not."""
    tri = V[F[f]]
    c = tri.mean(axis=0)
    eps = 1e-5 * caster.extent
    t_free = caster.first_hit(c[None] + dirs * eps, dirs)
    lo, hi = safety.safe_distance, vis.max_range
    dists = lo + (hi - lo) * fractions
    pos = (c[None, None] + dirs[:, None] * dists[None, :, None])
    free = dists[None, :] < t_free[:, None] - eps
    pos = pos[free]
    if len(pos) == 0:
        return None, "no free line of sight from the centre"
    d = c - pos
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rel = tri[None] - pos[:, None]
    dist_v = np.linalg.norm(rel, axis=2)
    along = np.einsum("kij,kj->ki", rel, d)
    geo = np.all((dist_v <= vis.max_range) & (along >= vis.cos_half * dist_v), axis=1)
    if not geo.any():
        return None, "never all three corners in range and cone"
    pos, d = pos[geo], d[geo]
    ok = safety.points_ok(pos)
    if not ok.any():
        return None, "every free, in-range position is unsafe"
    pos, d = pos[ok], d[ok]
    occ = caster.occluded(np.repeat(pos, 3, axis=0), np.tile(tri, (len(pos), 1)), vis.end_margin).reshape(-1, 3)
    good = np.nonzero(~occ.any(axis=1))[0]
    if len(good) == 0:
        return None, "a corner is hidden from every safe position"
    j = good[0]
    return (pos[j], d[j]), "attainable"


def ceiling(source, params, n_dirs=2000, n_dist=12, covered=None, sample=0):
    loaded, params, V, F, caster, safety, vis, inspectable = models(source, params)
    if covered is None:
        covered = planner_core.plan(loaded, params).facet_covered
    unseen = np.nonzero(~covered & inspectable)[0]
    n_unseen = len(unseen)
    if sample and sample < n_unseen:
        # a random sample of the unseen facets: the ceiling below is then an estimate
        unseen = np.random.default_rng(0).choice(unseen, sample, replace=False)
    dirs = fibonacci_sphere(n_dirs)
    fractions = np.linspace(0.0, 1.0, n_dist)
    reasons: dict[str, int] = {}
    found = []
    for f in unseen:
        hit, why = search_facet(f, V, F, caster, safety, vis, dirs, fractions)
        reasons[why] = reasons.get(why, 0) + 1
        if hit is not None:
            # check with the planner's own visibility call
            seen = vis.visible_facets(hit[0], hit[1])[0]
            assert f in seen and safety.points_ok(hit[0][None])[0]
            found.append((f, hit))
    n_insp = int(inspectable.sum())
    now = int((covered & inspectable).sum())
    attainable = len(found) * n_unseen / max(1, len(unseen))
    return {"inspectable": n_insp, "covered": now, "coverage": now / n_insp, "unseen": n_unseen,
            "searched": len(unseen), "attainable": attainable, "ceiling": (now + attainable) / n_insp, "reasons": reasons,
            "found": found}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("case")
    ap.add_argument("--directions", type=int, default=2000)
    ap.add_argument("--distances", type=int, default=12)
    ap.add_argument("--sample", type=int, default=0, help="search only this many unseen facets (random)")
    args = ap.parse_args(argv)
    if args.case in SYNTHETIC:
        source, params = SYNTHETIC[args.case](), {}
    else:
        source, params = MESHES / args.case, CASES[args.case][0]
    t0 = time.perf_counter()
    out = ceiling(source, params, args.directions, args.distances, sample=args.sample)
    print(f"{args.case}: coverage_inspectable {out['coverage']:.4f} ({out['covered']}/{out['inspectable']}), "
          f"unseen {out['unseen']} ({out['searched']} searched), attainable {out['attainable']:.0f} -> ceiling {out['ceiling']:.4f} "
          f"({time.perf_counter() - t0:.0f} s)")
    for why, n in sorted(out["reasons"].items(), key=lambda x: -x[1]):
        print(f"  {n:6d}  {why}")


if __name__ == "__main__":
    sys.exit(main())

"""Coverage, viewpoints, path length and planning time on every shared mesh and synthetic structure
(the integration-test cases), median of a few warm runs in one process: for before/after
comparisons of the coverage stage. Compare ratios within one run of one machine.

    .venv/bin/python -m bench.coverage_table --runs 3 --json out.json [--only cgal_man.stl,...]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

import planner_core
from tests.conftest import MESHES
from tests.core.test_integration_meshes import CASES, SYNTHETIC


def cases(only=None):
    for name, (params, _) in sorted(CASES.items()):
        if not only or name in only:
            yield name, MESHES / name, params
    for name, make in SYNTHETIC.items():
        if not only or name in only:
            yield name, make(), {}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json")
    ap.add_argument("--only", default="")
    args = ap.parse_args(argv)
    only = set(filter(None, args.only.split(",")))
    rows = {}
    print(f"| case | coverage_inspectable | viewpoints | path_length m | total s | coverage s |")
    print("|---|---|---|---|---|---|")
    for name, source, params in cases(only):
        runs = []
        for _ in range(args.runs):
            s = planner_core.plan(source, params).stats
            runs.append(s)
        s = runs[-1]   # the plan is deterministic; times are the medians
        row = {"coverage_inspectable": s["coverage_inspectable"], "viewpoints": s["viewpoints"],
               "path_length": s["path_length"],
               "total_s": statistics.median(r["timings"]["total"] for r in runs),
               "coverage_s": statistics.median(r["timings"].get("coverage", 0.0) for r in runs),
               "gap_fill_viewpoints": s.get("gap_fill_viewpoints", 0)}
        rows[name] = row
        print(f"| {name} | {row['coverage_inspectable']:.4f} | {row['viewpoints']} | {row['path_length']:.1f} | "
              f"{row['total_s']:.2f} | {row['coverage_s']:.2f} |", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    sys.exit(main())

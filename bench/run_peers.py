"""`make bench-peers`: ours beside a QGroundControl-style structure scan and the two-stage planner
(greedy set cover + LKH tour), in one run, on every shared mesh, the synthetic wind turbine and the
paper-scale Big Ben. Each case in a fresh process (bench.peer_case); writes bench/results/peers.md
and bench/results/peers.json.

This machine has 2 shared, noisy cores: compare ratios within one run, not absolute seconds.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from pathlib import Path

from bench.cases import case_names

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results"
COMMAND = "make bench-peers  (python -m bench.run_peers)"
SKIP = {"bunny_100k", "bunny_500k", "sample_tower_two_arms"}   # too slow, or not in the set; pass by name to include
CASE_TIMEOUT_S = 300
METHODS = ("spiral", "structure_scan", "two_stage")
# the targets of issue 7 apply to towers and statues; the rest are reported the same way
KIND = {"eth_bigben.stl": "tower", "paper_bigben": "tower", "osrf_water_tower.stl": "tower",
        "fg_water_tower.stl": "tower", "fg_coolingtower.stl": "tower", "bscout_elevated_tank.stl": "tower",
        "wind_turbine": "tower", "eth_hoa_hakanaia.stl": "statue", "cgal_man.stl": "statue",
        "npm_bunny.stl": "statue", "cgal_cactus.stl": "statue", "aco_model1.stl": "building"}


def main(argv: list[str]) -> int:
    if argv[:1] == ["--markdown"]:       # re-render peers.md from peers.json (e.g. after editing peers_notes.md)
        doc = json.loads((RESULTS / "peers.json").read_text())
        (RESULTS / "peers.md").write_text(markdown(doc))
        print(f"wrote {RESULTS / 'peers.md'} from peers.json of {doc['meta']['date']}")
        return 0
    names = argv or [n for n in case_names() if n not in SKIP]
    rows = []
    started = time.perf_counter()
    for name in names:
        t = time.perf_counter()
        try:
            r = subprocess.run([sys.executable, "-m", "bench.peer_case", name], capture_output=True, text=True,
                               timeout=CASE_TIMEOUT_S, cwd=REPO)
        except subprocess.TimeoutExpired:
            rows.append({"mesh": name, "error": f"timed out after {CASE_TIMEOUT_S} s"})
            print(f"{name}: timed out", file=sys.stderr)
            continue
        if r.returncode != 0:
            err = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "failed"
            print(f"{name}: FAILED\n{r.stderr[-2000:]}", file=sys.stderr)
            rows.append({"mesh": name, "error": err})
            continue
        row = json.loads(r.stdout.strip().splitlines()[-1])
        row["kind"] = KIND.get(name, "other")
        rows.append(row)
        line = "  ".join(f"{m} cov {s['coverage']:.3f} path {s['path_length']:7.1f} {s['time_s']:6.2f}s"
                         if "error" not in s else f"{m} ERROR" for m, s in row["methods"].items())
        print(f"{name:26s} {row['triangles']:6d}  {line}  ({time.perf_counter() - t:.0f} s)", flush=True)
    meta = {"command": COMMAND, "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": f"{platform.machine()}, {platform.python_version()}, 2 shared noisy cores",
            "wall_s": round(time.perf_counter() - started, 1)}
    RESULTS.mkdir(exist_ok=True)
    doc = document(rows, meta)
    (RESULTS / "peers.json").write_text(json.dumps(doc, indent=1, default=float))
    (RESULTS / "peers.md").write_text(markdown(doc))
    print(f"wrote {RESULTS / 'peers.md'} and peers.json in {meta['wall_s']:.0f} s")
    return 0


def document(rows: list[dict], meta: dict) -> dict:
    """peers.json: {"meta", "meshes": [{"mesh", "triangles", "kind", "params", "camera", "methods": {method: M}}]}
    with M the figures bench.peer_case printed for that method (or {"error"})."""
    return {"meta": meta, "meshes": [
        {"mesh": r["mesh"], "triangles": r.get("triangles"), "kind": r.get("kind", KIND.get(r["mesh"], "other")),
         "params": r.get("params"), "camera": r.get("camera"), "methods": r.get("methods", {}),
         **({"error": r["error"]} if "error" in r else {})}
        for r in rows]}


def _ratio(a, b):
    return a / b if b else float("inf")


def targets(row) -> dict:
    """The issue's two targets on one mesh, or None where a method failed."""
    ms = row["methods"]
    out = {}
    sp, ss, ts = (ms.get(k, {}) for k in METHODS)
    if "coverage" in sp and "coverage" in ts:
        speed = _ratio(ts["time_s"], sp["time_s"])
        out["two_stage"] = {"speedup": speed, "coverage_gap": sp["coverage"] - ts["coverage"],
                            "met": bool(speed >= 20.0 and sp["coverage"] >= ts["coverage"] - 0.01)}
    if "coverage" in sp and "coverage" in ss:
        out["structure_scan"] = {"coverage_gap": sp["coverage"] - ss["coverage"],
                                 "path_ratio": _ratio(sp["path_length"], ss["path_length"]),
                                 "met": bool(sp["coverage"] > ss["coverage"] and sp["path_length"] <= ss["path_length"]),
                                 # the same facets seen (e.g. both 100 %) on no longer a path: not "higher", so not met
                                 "tie": bool(sp["coverage"] == ss["coverage"] and sp["path_length"] <= ss["path_length"])}
    return out


def markdown(doc) -> str:
    meta, rows = doc["meta"], doc["meshes"]
    out = ["# Peers benchmark: ours beside a structure scan and a two-stage planner (issue 7)", "",
           f"Command: `{meta['command']}` on {meta['date']} ({meta['machine']}); whole run {meta['wall_s']:.0f} s.", "",
           "Same loaded mesh, camera (fov_deg cone, max_range 1.5 x view_distance), visibility (planner_core "
           "VisibilityModel), coverage count (facets of the mesh as loaded, and area), safety (SafetyModel: "
           "safe_distance, ground at the lowest z) and certified connections (segments_clear, else DetourPlanner, "
           "else the viewpoint is dropped and counted) for all three methods: they differ only in how viewpoints "
           "are chosen and ordered. Time = each method's own planning seconds from the loaded mesh, its models built "
           "inside its timer; median of up to 3 warm runs in a fresh process per mesh. min clearance: values at "
           "10 x safe_distance are that cap (the path stays farther).", "",
           "## Figures", "",
           "| mesh | kind | triangles | method | coverage | area | viewpoints | path m | time s | min clear m | detours | dropped |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['mesh']} | | | failed: {r['error']} |")
            continue
        for m in METHODS:
            s = r["methods"].get(m, {})
            if "error" in s or not s:
                out.append(f"| {r['mesh']} | {r['kind']} | {r['triangles']} | {m} | failed: {s.get('error', 'not run')} |")
                continue
            dropped = s.get("unreachable_dropped", 0)
            out.append(f"| {r['mesh']} | {r['kind']} | {r['triangles']} | {m} | {s['coverage']:.4f} | {s['coverage_area']:.4f} | "
                       f"{s['viewpoints']} | {s['path_length']:.1f} | {s['time_s']:.2f} | {s['min_clearance']:.2f} | "
                       f"{s.get('detours', 0)} | {dropped} |")
    out += ["", "## Ratios ours / baseline per mesh", "",
            "coverage: ours minus baseline, in points (facet count). Targets (issue 7): ours >= 20x faster than the "
            "two-stage planner at no more than 1 point lower coverage; ours with higher coverage than the structure "
            "scan at no longer a path (towers and statues).", "",
            "| mesh | kind | time ours/two-stage | speed-up | coverage vs two-stage | path ours/two-stage | two-stage target | "
            "time ours/scan | coverage vs scan | path ours/scan | scan target |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    met = {"two_stage": [0, 0], "structure_scan": [0, 0]}
    ties = 0
    for r in rows:
        if "error" in r:
            continue
        ms = r["methods"]
        tg = targets(r)
        sp, ss, ts = (ms.get(k, {}) for k in METHODS)
        cells = [r["mesh"], r["kind"]]
        if "two_stage" in tg:
            t = tg["two_stage"]
            cells += [f"{_ratio(sp['time_s'], ts['time_s']):.3f}", f"{t['speedup']:.1f}x", f"{100 * t['coverage_gap']:+.2f}",
                      f"{_ratio(sp['path_length'], ts['path_length']):.2f}", "met" if t["met"] else "**not met**"]
            if r["kind"] in ("tower", "statue"):
                met["two_stage"][0] += t["met"]; met["two_stage"][1] += 1
        else:
            cells += ["-"] * 5
        if "structure_scan" in tg:
            t = tg["structure_scan"]
            cells += [f"{_ratio(sp['time_s'], ss['time_s']):.3f}", f"{100 * t['coverage_gap']:+.2f}", f"{t['path_ratio']:.2f}",
                      "met" if t["met"] else "not met (same coverage, shorter path)" if t["tie"] else "**not met**"]
            if r["kind"] in ("tower", "statue"):
                met["structure_scan"][0] += t["met"]; met["structure_scan"][1] += 1
                ties += t["tie"]
        else:
            cells += ["-"] * 4
        out.append("| " + " | ".join(cells) + " |")
    out += ["", f"Towers and statues: two-stage target met on {met['two_stage'][0]} of {met['two_stage'][1]}, "
                f"structure-scan target met on {met['structure_scan'][0]} of {met['structure_scan'][1]} "
                f"(on {ties} more ours sees the same facets as the scan, e.g. both 100 %, on a shorter path).", ""]
    notes = RESULTS / "peers_notes.md"
    if notes.exists():
        out += [notes.read_text().rstrip(), ""]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

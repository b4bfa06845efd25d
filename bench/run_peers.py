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


CAMERA_CASE_TIMEOUT_S = 900
# the camera-grade case (issue 15) runs alone (--camera-grade) on the meshes that plan camera-grade in a
# minute or two; the others are named in peers.md, with the reason CAMERA_NOT_RUN gives where it has one
CAMERA_MESHES = ("eth_bigben.stl", "eth_hoa_hakanaia.stl", "cgal_cactus.stl", "npm_bunny.stl", "fg_water_tower.stl",
                 "bscout_elevated_tank.stl", "osrf_water_tower.stl", "aco_model1.stl")
CAMERA_NOT_RUN: dict[str, str] = {}


def _option(argv: list[str], name: str) -> tuple[list[str], str | None]:
    """argv without `name VALUE`, and VALUE (None when absent)."""
    if name not in argv:
        return argv, None
    i = argv.index(name)
    if i + 1 >= len(argv):
        raise SystemExit(f"{name} needs a value")
    return argv[:i] + argv[i + 2:], argv[i + 1]


def main(argv: list[str]) -> int:
    argv, meshes = _option(argv, "--meshes")
    if "--camera-grade" in argv:
        return camera_grade([m for m in (meshes.split(",") if meshes else CAMERA_MESHES) if m])
    if meshes:
        argv = argv + meshes.split(",")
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
    previous = RESULTS / "peers.json"
    if previous.exists():        # the camera-grade case is run on its own (--camera-grade): keep it
        kept = json.loads(previous.read_text()).get("camera_grade")
        if kept is not None:
            doc["camera_grade"] = kept
    (RESULTS / "peers.json").write_text(json.dumps(doc, indent=1, default=float))
    (RESULTS / "peers.md").write_text(markdown(doc))
    print(f"wrote {RESULTS / 'peers.md'} and peers.json in {meta['wall_s']:.0f} s")
    return 0


def run_case(name: str, extra: list[str], timeout_s: float) -> dict:
    """One case in a fresh process (bench.peer_case): its JSON line, or {"mesh", "error"}."""
    try:
        r = subprocess.run([sys.executable, "-m", "bench.peer_case", *extra, name], capture_output=True, text=True,
                           timeout=timeout_s, cwd=REPO)
    except subprocess.TimeoutExpired:
        print(f"{name}: timed out", file=sys.stderr)
        return {"mesh": name, "error": f"timed out after {timeout_s:.0f} s"}
    if r.returncode != 0:
        print(f"{name}: FAILED\n{r.stderr[-2000:]}", file=sys.stderr)
        return {"mesh": name, "error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "failed"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def camera_grade(names: list[str]) -> int:
    """The camera-grade case alone on `names`, merged into peers.json under `camera_grade` (the paper-mode
    content is kept), peers.md re-rendered."""
    from bench.cases import CAMERA_GRADE
    from planner_core.camera import resolve_camera

    started = time.perf_counter()
    rows = []
    for name in names:
        t = time.perf_counter()
        row = run_case(name, ["--camera-grade"], CAMERA_CASE_TIMEOUT_S)
        rows.append({k: row[k] for k in ("mesh", "triangles", "methods", "error") if k in row})
        if "methods" in row:
            line = "  ".join(f"{m} 1v {s['coverage_1view']:.3f} 3v {s['coverage_3view']:.3f} path {s['path_length']:7.1f}"
                             if "error" not in s else f"{m} ERROR" for m, s in row["methods"].items())
            print(f"{name:26s} {line}  ({time.perf_counter() - t:.0f} s)", flush=True)
    path = RESULTS / "peers.json"
    doc = json.loads(path.read_text()) if path.exists() else {"meta": {}, "meshes": []}
    # rows of meshes not run now are kept (a subset run adds to the case rather than replacing it)
    fresh = {r["mesh"] for r in rows}
    now = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    previous = doc.get("camera_grade", {})
    # each row says which run it is from (rows kept from a run before per-row dates take its date)
    kept = [{**r, "run": r.get("run", previous.get("meta", {}).get("date", "?"))}
            for r in previous.get("meshes", []) if r["mesh"] not in fresh]
    rows = kept + [{**r, "run": now} for r in rows]
    camera = resolve_camera(CAMERA_GRADE["camera"])
    doc["camera_grade"] = {
        "camera": {"preset": CAMERA_GRADE["camera"], **camera.model_dump()},
        "gsd_mm": CAMERA_GRADE["gsd_mm"], "max_incidence_deg": CAMERA_GRADE["max_incidence_deg"],
        "min_views": CAMERA_GRADE["min_views"],
        "meta": {"command": "python -m bench.run_peers --camera-grade [--meshes A,B]",
                 "date": now, "wall_s": round(time.perf_counter() - started, 1)},
        "not_run": {k: CAMERA_NOT_RUN.get(k, "not in the default camera-grade set (CAMERA_MESHES); pass it with --meshes")
                    for k in KIND if k not in {r["mesh"] for r in rows}},
        "meshes": rows}
    path.write_text(json.dumps(doc, indent=1, default=float))
    (RESULTS / "peers.md").write_text(markdown(doc))
    print(f"merged camera_grade into {path}, wrote peers.md")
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
    if "camera_grade" in doc:
        out += camera_markdown(doc["camera_grade"])
    notes = RESULTS / "peers_notes.md"
    if notes.exists():
        out += [notes.read_text().rstrip(), ""]
    return "\n".join(out) + "\n"


def camera_markdown(cg: dict) -> list[str]:
    cam = cg["camera"]
    meta = cg.get("meta", {})
    out = ["## Camera-grade case (issue 15)", "",
           f"Command: `{meta.get('command', '')}` on {meta.get('date', '?')}; whole run {meta.get('wall_s', 0):.0f} s; "
           "one run per method (no repeats).", "",
           f"Camera {cam.get('preset', '')} ({cam['sensor_width_mm']} x {cam['sensor_height_mm']} mm, "
           f"{cam['focal_length_mm']} mm lens, {cam['image_width_px']} x {cam['image_height_px']} px), "
           f"GSD {cg['gsd_mm']} mm/px, incidence at most {cg['max_incidence_deg']} degrees, {cg['min_views']} photos "
           "per facet. All three judged by planner_core.camera's contract and count (camera_coverage: frame, range, "
           "occlusion, GSD and incidence at the centroid, views 5 degrees apart). Coverage over all facets.", "",
           "| mesh | triangles | method | 1 photo | 3 photos | viewpoints | path m | time s | min clear m | "
           "path ours/two-stage | 3-photo vs two-stage |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    runs: dict[str, list[str]] = {}
    for r in cg["meshes"]:
        runs.setdefault(r.get("run", meta.get("date", "?")), []).append(r["mesh"])
        if "error" in r:
            out.append(f"| {r['mesh']} | | failed: {r['error']} |")
            continue
        sp, ts = r["methods"].get("spiral", {}), r["methods"].get("two_stage", {})
        for m in METHODS:
            s = r["methods"].get(m, {})
            if "error" in s or not s:
                out.append(f"| {r['mesh']} | {r['triangles']} | {m} | failed: {s.get('error', 'not run')} |")
                continue
            cmp = ["", ""]
            if m == "spiral" and "path_length" in ts:
                cmp = [f"{_ratio(sp['path_length'], ts['path_length']):.2f}",
                       f"{100 * (sp['coverage_3view'] - ts['coverage_3view']):+.1f} pt"]
            out.append(f"| {r['mesh']} | {r['triangles']} | {m} | {s['coverage_1view']:.3f} | {s['coverage_3view']:.3f} | "
                       f"{s['viewpoints']} | {s['path_length']:.1f} | {s['time_s']:.1f} | {s['min_clearance']:.2f} | "
                       + " | ".join(cmp) + " |")
    if len(runs) > 1:
        out += ["", "Rows by run (a subset run keeps the other meshes' rows; the command line above is the last run's):", ""]
        out += [f"- run of {date}: {', '.join(names)}" for date, names in sorted(runs.items())]
    if cg.get("not_run"):
        out += ["", "Not run in the camera-grade case:", ""]
        out += [f"- {k}: {v}" for k, v in cg["not_run"].items()]
    return out + [""]


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

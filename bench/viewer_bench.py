"""Time GET /plans/<id>/preview.png (target: under 2 s for a 20k-triangle mesh) and compare renderers.

`.venv/bin/python -m bench.viewer_bench` starts an embedded stack (SQLite, filesystem broker), plans
cgal_man (34,986 triangles, scaled to 30 m) and times the preview over HTTP, cold (the API loads
and parses the stored mesh) and warm (mesh cached). In process it splits the time into load, render
and PNG encoding, and, when matplotlib can be imported (it is not a dependency: install it aside,
e.g. `pip install --target /tmp/mpl matplotlib` and set MPL_PATH=/tmp/mpl), renders the same
scene with matplotlib Agg for comparison. Writes bench/results/viewer.md.
"""

from __future__ import annotations

import base64
import io
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import httpx
import numpy as np

from api.render import Canvas, encode_png, render_plan, shaded_colours, view_basis
from planner_core import PlanParams, load_mesh
from spiral_inspect.service_stack import ServiceStack, wait_for_status

REPO = Path(__file__).resolve().parents[1]
MESHES = Path(os.environ.get("SPIRAL_SHARED", REPO.parent / "shared")) / "meshes"
OUT = REPO / "bench" / "results" / "viewer.md"
CASES = [("cgal_man.stl", {"scale": 30, "view_distance": 8, "safe_distance": 1}),
         ("aco_model1.stl", {"view_distance": 20, "safe_distance": 2.5})]
WARM_RUNS = 5


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t


def matplotlib_render(vertices, faces, normals, covered, width=800, height=600) -> bytes | None:
    """The same facets with matplotlib Agg: depth-sorted polygons (painter's algorithm, no z-buffer)."""
    if os.environ.get("MPL_PATH"):
        sys.path.append(os.environ["MPL_PATH"])    # after the venv, so its numpy stays the one in use
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import PolyCollection
    except ImportError:
        return None
    basis = view_basis()
    canvas = Canvas(width, height, vertices, basis)
    s = canvas.project(vertices)[faces]
    order = np.argsort(-s[:, :, 2].mean(axis=1))        # far to near
    fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.axis("off")
    colours = shaded_colours(normals, covered, basis)[order] / 255
    ax.add_collection(PolyCollection(s[order, :, :2], facecolors=colours, edgecolors="none", antialiased=False))
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def main() -> None:
    rows, split, compare = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        stack = ServiceStack({"DATABASE_URL": f"sqlite:///{tmp}/bench.sqlite3", "BROKER_URL": f"filesystem://{tmp}/broker",
                              "PROGRESS_INTERVAL_S": "1"}, Path(tmp), name="viewer-bench")
        stack.start()
        try:
            with httpx.Client(base_url=stack.url, timeout=600) as c:
                for name, params in CASES:
                    data = (MESHES / name).read_bytes()
                    plan = c.post("/plans", files={"mesh": (name, data)}, data={"params": json.dumps(params)}).json()
                    plan = wait_for_status(c, plan["id"], timeout=600, interval=0.5)
                    assert plan["status"] == "succeeded", plan
                    url = plan["links"]["preview"]
                    r, cold = timed(c.get, url)
                    assert r.status_code == 200 and r.headers["content-type"] == "image/png", r.text
                    warm = [timed(c.get, url)[1] for _ in range(WARM_RUNS)]
                    rows.append((name, plan["mesh"]["triangles"], cold, statistics.median(warm), max(warm), len(r.content)))

                    loaded, t_load = timed(load_mesh, data, PlanParams(**plan["params"]), name)
                    surf = loaded.surface
                    doc = c.get(plan["links"]["plan"]).json()
                    bits = c.get(f"/plans/{plan['id']}/coverage").json()
                    covered = np.unpackbits(np.frombuffer(base64.b64decode(bits["bits"]), np.uint8),
                                            count=bits["facets"], bitorder="little").astype(bool)
                    args = (surf.vertices, surf.faces, surf.face_normals, covered, doc)
                    image, t_render = timed(render_plan, *args)
                    _, t_png = timed(encode_png, image)
                    split.append((name, t_load, t_render, t_png))
                    png, t_mpl = timed(matplotlib_render, surf.vertices, surf.faces, surf.face_normals, covered)
                    if png is not None:
                        compare.append((name, len(surf.faces), t_render + t_png, t_mpl))
        finally:
            stack.stop()

    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        "# Plan viewer benchmark: PNG preview",
        "",
        f"Produced by `.venv/bin/python -m bench.viewer_bench` on {now}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}; embedded stack (SQLite, filesystem broker), API on this machine (loopback).",
        "",
        "## GET /plans/<id>/preview.png, 800 x 600 (target: under 2 s for a 20k-triangle mesh)",
        "",
        "Cold: the first request, the API loads the stored mesh with the planner's loader. Warm: the processed mesh "
        f"is cached in the API process (LRU of 8 plans); median and max of {WARM_RUNS}.",
        "",
        "| mesh | triangles | cold | warm (median) | warm (max) | PNG bytes |",
        "|---|---|---|---|---|---|",
        *[f"| {n} | {t} | **{c:.3f} s** | {w:.3f} s | {m:.3f} s | {b} |" for n, t, c, w, m, b in rows],
        "",
        "## Where the time goes (in process)",
        "",
        "| mesh | load_mesh | rasterise | PNG encode |",
        "|---|---|---|---|",
        *[f"| {n} | {a:.3f} s | {b:.3f} s | {c:.3f} s |" for n, a, b, c in split],
        "",
        "## numpy z-buffer vs matplotlib Agg (same facets, 800 x 600, render + PNG)",
        "",
    ]
    if compare:
        lines += ["| mesh | triangles | numpy z-buffer (api/render.py) | matplotlib Agg, painter's algorithm |",
                  "|---|---|---|---|",
                  *[f"| {n} | {t} | {a:.3f} s | {b:.3f} s |" for n, t, a, b in compare]]
    else:
        lines += ["matplotlib not importable: comparison not run (set MPL_PATH, see the module docstring)."]
    lines += ["", "pyrender/OSMesa was not measured: it needs a system OSMesa library and two Python packages (pyrender, "
              "PyOpenGL) for one picture, where the numpy rasteriser needs nothing new."]
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

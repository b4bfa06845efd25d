"""The plan viewer in real headless Chromium (Debian's, driven by Playwright), its data endpoints and the PNG preview.

Screenshots go to tests/artifacts/ (gitignored) for a person to look at.
"""

from __future__ import annotations

import base64
import io
import struct
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import expect, sync_playwright

from planner_core import PlanParams, load_mesh
from spiral_inspect.service_stack import wait_for_status

from .conftest import REPO, assert_error, mesh_path, post_mesh

pytestmark = pytest.mark.services   # every test here starts a stack or a server of its own

ARTIFACTS = REPO / "tests" / "artifacts"
CHROMIUM = "/usr/bin/chromium"
# Chromium's own switches for a quiet, isolated headless run; Playwright adds --headless and a fresh
# --user-data-dir. SwiftShader is Chromium's software WebGL: with --disable-gpu it is what draws.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader"]
# a mesh with gaps: the tank's braced legs hide facets from every safe viewpoint (about 46 of 276)
GAPPY = ("bscout_elevated_tank.stl", {"view_distance": 3, "safe_distance": 0.5})
# several seconds of planning (thin braced legs: many detours)
SLOW = ("osrf_water_tower.stl", {})
# a camera-grade plan of a few seconds, geo-referenced (north 30 degrees off the mesh +y), with a ceiling
# low enough to be in the first view, an obstacle mesh (a crane beside the statue) and a keep-out box
CAMERA = ("eth_hoa_hakanaia.stl", {
    "camera": "mavic3e_wide", "gsd_mm": 8, "max_altitude_m": 40, "heading_deg": 30,
    "origin": {"lat": 47.0, "lon": 8.0, "ground_alt": 400, "alt_datum": "egm96"},
    "keep_out": [{"min": [-20, -20, -9.7], "max": [-15, -10, 0], "name": "site office"}]})
CRANE = ([20.0, -3.0, -9.7], [24.0, 1.0, 8.0])


def colour_share(rgb: np.ndarray) -> tuple[float, float]:
    """Shares of the image that are the covered green and the uncovered red, under any shading."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    green = (g > r + 40) & (g > b + 40)
    red = (r > g + 60) & (r > b + 60)
    return float(green.mean()), float(red.mean())


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def gappy_plan(embedded) -> dict:
    """A plan with uncovered facets, posted and left to finish (tests that need it finished wait)."""
    import httpx

    name, params = GAPPY
    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        # a slow plan ahead of it in the queue (the stack has one worker), so a page opened at once
        # finds the gappy plan still queued however fast the planner is
        ahead = post_mesh(c, mesh_path(SLOW[0]), SLOW[1])
        assert ahead.status_code == 202, ahead.text
        r = post_mesh(c, mesh_path(name), params)
        assert r.status_code == 202, r.text
        return r.json()


def box_stl(lo, hi) -> bytes:
    import trimesh

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))
    return box.export(file_type="stl")


@pytest.fixture(scope="module")
def camera_plan(embedded) -> dict:
    """The CAMERA plan with the CRANE obstacle, finished."""
    import json

    import httpx

    name, params = CAMERA
    files = [("mesh", (name, mesh_path(name).read_bytes(), "application/octet-stream")),
             ("obstacles", ("crane.stl", box_stl(*CRANE), "application/octet-stream"))]
    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        r = c.post("/plans", files=files, data={"params": json.dumps(params)})
        assert r.status_code == 202, r.text
        plan = wait_for_status(c, r.json()["id"])
    assert plan["status"] == "succeeded", plan
    return plan


def open_page(browser, url: str):
    """A page that records console errors, uncaught exceptions and any request leaving the host."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    problems: list[str] = []
    host = urlparse(url).netloc

    page.on("console", lambda m: problems.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))

    def only_local(route):
        if urlparse(route.request.url).netloc != host and not route.request.url.startswith(("data:", "blob:")):
            problems.append(f"external request: {route.request.url}")
            return route.abort()
        return route.continue_()

    page.route("**/*", only_local)
    # every state the page passes through, and a marker that a reload would lose
    page.add_init_script("""
        window.__states = []; window.__loadedOnce = true;
        // 'interactive': the body is parsed and the page's (deferred) module has not run yet
        document.addEventListener('readystatechange', () => {
          if (document.readyState !== 'interactive') return;
          new MutationObserver(() => window.__states.push(document.body.dataset.state))
            .observe(document.body, {attributes: true, attributeFilter: ['data-state']});
        });
    """)
    page.goto(url)
    return page, problems


@pytest.mark.slow
def test_viewer_shows_progress_then_the_plan(embedded, browser, gappy_plan):
    ARTIFACTS.mkdir(exist_ok=True)
    plan_id = gappy_plan["id"]
    page, problems = open_page(browser, f"{embedded.url}/plans/{plan_id}/view")
    try:
        # opened while the plan is queued or running: progress, then the result with no reload
        page.wait_for_selector("body[data-state=ready], body[data-state=error]", state="attached", timeout=60_000)
        assert page.get_attribute("body", "data-state") == "ready", page.inner_text("#panel")
        states = page.evaluate("window.__states")
        assert "progress" in states, states
        assert page.evaluate("window.__loadedOnce === true")
    finally:
        page.close()
    assert problems == []


@pytest.mark.slow
def test_viewer_draws_a_finished_plan_with_its_stats(embedded, browser, gappy_plan):
    import httpx

    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        plan = wait_for_status(c, gappy_plan["id"])
    assert plan["status"] == "succeeded", plan
    stats = plan["stats"]
    page, problems = open_page(browser, f"{embedded.url}{plan['links']['view']}")
    try:
        page.wait_for_selector("body[data-state=ready], body[data-state=error]", state="attached", timeout=60_000)
        assert page.get_attribute("body", "data-state") == "ready", page.inner_text("#panel")
        page.screenshot(path=str(ARTIFACTS / "viewer.png"))
        shot = np.asarray(Image.open(io.BytesIO(page.locator("#scene canvas").screenshot())).convert("RGB"))
        green, red = colour_share(shot)
        assert green > 0.01 and red > 0.0005, (green, red)      # the structure, covered and uncovered facets
        assert len(np.unique(shot.reshape(-1, 3), axis=0)) > 50  # shaded, not a flat fill

        # the panel shows what the API reports
        shown = {row.get_attribute("data-stat"): row.get_attribute("data-value")
                 for row in page.locator("#stats tr").all()}
        expected = {k: stats[k] for k in ("coverage", "coverage_area", "coverage_inspectable", "viewpoints",
                                          "path_length", "min_clearance")}
        expected["planning_time_s"] = stats["timings"]["total"]
        for key in ("flight_time_s", "sorties"):
            if key in stats:
                expected[key] = stats[key]
        for key, value in expected.items():
            assert float(shown[key]) == pytest.approx(value, rel=1e-12), key
        assert page.inner_text("[data-stat=viewpoints] td") == str(stats["viewpoints"])
        assert page.get_attribute("#warnings", "data-count") == str(len(stats["warnings"]))
        for warning in stats["warnings"]:
            assert warning in page.inner_text("#warnings")

        # the structure layer off: no coverage colours left
        page.uncheck("input[data-layer=mesh]")
        hidden = np.asarray(Image.open(io.BytesIO(page.locator("#scene canvas").screenshot())).convert("RGB"))
        assert colour_share(hidden)[0] < 0.001
        Image.fromarray(hidden).save(ARTIFACTS / "viewer-no-mesh.png")
    finally:
        page.close()
    assert problems == []


def test_plan_list_page(embedded, browser, gappy_plan):
    import httpx

    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        wait_for_status(c, gappy_plan["id"])
    page, problems = open_page(browser, f"{embedded.url}/")
    try:
        row = page.locator(f"tr[data-plan='{gappy_plan['id']}']")
        row.wait_for(timeout=30_000)
        assert row.get_attribute("data-status") == "succeeded"
        assert row.locator("a", has_text="view").get_attribute("href") == gappy_plan["links"]["view"]
        assert row.locator("a", has_text="csv").count() == 1
        # an expect, not wait_for_function: that evaluates a string in the page, which its CSP refuses
        expect(row.locator("img")).to_have_js_property("naturalWidth", 160, timeout=30_000)
        page.screenshot(path=str(ARTIFACTS / "plans.png"))
    finally:
        page.close()
    assert problems == []


def test_api_docs_work_offline(embedded, browser):
    """/docs is Swagger UI from the service's own files (it came from a CDN): with every other host
    refused, the page draws every operation of the OpenAPI document, under its CSP."""
    import httpx

    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        operations = sum(len(methods) for methods in c.get("/openapi.json").json()["paths"].values())
    page, problems = open_page(browser, f"{embedded.url}/docs")
    try:
        page.wait_for_selector(".opblock", timeout=60_000)
        assert page.locator(".opblock").count() == operations
        page.locator(".opblock-summary", has_text="/plans/{plan_id}/coverage").first.click()
        page.wait_for_selector(".opblock.is-open", timeout=30_000)
        page.screenshot(path=str(ARTIFACTS / "docs.png"))
    finally:
        page.close()
    assert problems == []


def test_preview_png_shows_covered_and_uncovered(embedded, gappy_plan):
    import httpx

    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        plan = wait_for_status(c, gappy_plan["id"])
        assert plan["stats"]["uncovered_facets"] > 0
        r = c.get(plan["links"]["preview"])
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        image = Image.open(io.BytesIO(r.content))
        image.load()     # decodes the whole stream: a broken PNG fails here
        assert image.format == "PNG" and image.size == (800, 600) and image.mode == "RGB"
        (ARTIFACTS / "preview.png").write_bytes(r.content)
        green, red = colour_share(np.asarray(image))
        assert green > 0.005 and red > 0.0005, (green, red)
        small = Image.open(io.BytesIO(c.get(plan["links"]["preview"], params={"width": 160, "height": 120}).content))
        assert small.size == (160, 120)
        assert_error(c.get(plan["links"]["preview"], params={"width": 5}), 422, "invalid_request")


def test_mesh_and_coverage_data(embedded, gappy_plan):
    """The buffers the page draws: the planner's loaded mesh, facet for facet, and the stored coverage."""
    import httpx

    name, _ = GAPPY
    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        plan = wait_for_status(c, gappy_plan["id"])
        body = c.get(f"/plans/{plan['id']}/mesh.bin").raise_for_status().content
        coverage = c.get(f"/plans/{plan['id']}/coverage").raise_for_status().json()
        openapi = c.get("/openapi.json").json()
    nv, nf = struct.unpack("<II", body[:8])
    assert len(body) == 8 + 12 * nv + 12 * nf
    vertices = np.frombuffer(body, "<f4", nv * 3, 8).reshape(-1, 3)
    faces = np.frombuffer(body, "<u4", nf * 3, 8 + 12 * nv).reshape(-1, 3)
    loaded = load_mesh(mesh_path(name).read_bytes(), PlanParams(**plan["params"]), name).surface
    assert nf == plan["mesh"]["triangles"] == plan["stats"]["facets"] == coverage["facets"]
    np.testing.assert_allclose(vertices[faces], loaded.vertices[loaded.faces], atol=1e-5)

    bits = np.unpackbits(np.frombuffer(base64.b64decode(coverage["bits"]), np.uint8), count=nf, bitorder="little")
    assert coverage["encoding"] == "bitset-lsb0-base64"
    assert int(bits.sum()) == coverage["covered_facets"] == plan["stats"]["covered_facets"]
    assert {"/plans/{plan_id}/mesh.bin", "/plans/{plan_id}/coverage", "/plans/{plan_id}/preview.png",
            "/plans/{plan_id}/view", "/"} <= set(openapi["paths"])


def test_viewer_data_errors_have_the_one_shape(embedded):
    import httpx

    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        for path in ("mesh.bin", "coverage", "preview.png", "gsd", "obstacles/0.bin"):
            assert_error(c.get(f"/plans/no-such-plan/{path}"), 404, "plan_not_found")
        assert c.get("/plans/no-such-plan/view").headers["content-type"].startswith("text/html")
        assert c.get("/static/vendor/three.LICENSE").status_code == 200
        assert_error(c.get("/static/nothing.js"), 404)


@pytest.mark.slow
def test_a_plan_stored_without_coverage_still_shows(embedded, browser):
    """Results stored before revision 0002 have no coverage: the data says so, the mesh draws grey."""
    import httpx
    from sqlalchemy import update

    from storage import Database, ResultRow

    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        plan = post_mesh(c, mesh_path("eth_hoa_hakanaia.stl"), {"view_distance": 10, "safe_distance": 2}).json()
        assert_error(c.get(f"/plans/{plan['id']}/preview.png"), 409, "plan_not_ready")
        plan = wait_for_status(c, plan["id"])
        assert plan["links"]["coverage"] == f"/plans/{plan['id']}/coverage"
        db = Database(embedded.env["DATABASE_URL"])
        with db.write() as s:
            s.execute(update(ResultRow).where(ResultRow.plan_id == plan["id"]).values(facet_covered=None))
        db.dispose()
        assert_error(c.get(f"/plans/{plan['id']}/coverage"), 404, "coverage_not_stored")
        assert c.get(f"/plans/{plan['id']}").json()["links"]["coverage"] is None   # the page asks for nothing
        preview = np.asarray(Image.open(io.BytesIO(c.get(plan["links"]["preview"]).content)).convert("RGB"))
    assert colour_share(preview)[1] < 0.0005
    page, problems = open_page(browser, f"{embedded.url}{plan['links']['view']}")
    try:
        page.wait_for_selector("body[data-state=ready], body[data-state=error]", state="attached", timeout=60_000)
        assert page.get_attribute("body", "data-state") == "ready", page.inner_text("#panel")
        assert "no coverage stored" in page.inner_text("#legend")
    finally:
        page.close()
    assert problems == []


def test_gsd_and_obstacle_data(embedded, camera_plan, gappy_plan):
    """GET /gsd decodes to the plan's own GSD figures; GET /obstacles/<k>.bin is the uploaded obstacle as
    the planner loaded it; the paper's mode has no GSD."""
    import httpx

    plan = camera_plan
    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        assert plan["links"]["gsd"] == f"/plans/{plan['id']}/gsd"
        gsd = c.get(plan["links"]["gsd"]).raise_for_status().json()
        coverage = c.get(plan["links"]["coverage"]).raise_for_status().json()
        doc = c.get(plan["links"]["plan"]).raise_for_status().json()
        crane = c.get(f"/plans/{plan['id']}/obstacles/0.bin")
        assert crane.status_code == 200 and crane.headers["content-type"] == "application/octet-stream"
        assert_error(c.get(f"/plans/{plan['id']}/obstacles/1.bin"), 404, "obstacle_not_found")
        paper = wait_for_status(c, gappy_plan["id"])
        assert paper["links"]["gsd"] is None
        assert "paper's mode" in assert_error(c.get(f"/plans/{paper['id']}/gsd"), 404, "gsd_not_stored")["message"]
    nf = plan["stats"]["facets"]
    assert gsd["facets"] == nf and gsd["encoding"] == "float16-le-base64" and gsd["unit"] == "mm/px"
    values = np.frombuffer(base64.b64decode(gsd["values"]), "<f2").astype(float)
    assert len(values) == nf and gsd["qualifying_facets"] == int(np.isfinite(values).sum())
    covered = np.unpackbits(np.frombuffer(base64.b64decode(coverage["bits"]), np.uint8), count=nf,
                            bitorder="little").astype(bool)
    # every covered facet has a qualifying photo (min_views 1), and no finite value is over the target
    assert np.isfinite(values[covered]).all() and values[np.isfinite(values)].max() <= gsd["gsd_mm"] == 8
    # the median of the decoded values over the covered facets is the plan's: half floats keep 11 bits
    assert np.median(values[covered]) == pytest.approx(plan["stats"]["gsd_mm"]["median"], rel=2 ** -10)
    assert np.percentile(values[covered], 95) == pytest.approx(plan["stats"]["gsd_mm"]["p95"], rel=2e-3)
    assert gsd["min_mm"] == values.min() and gsd["max_mm"] == values[np.isfinite(values)].max()

    body = crane.content
    nv, nfo = struct.unpack("<II", body[:8])
    vertices = np.frombuffer(body, "<f4", nv * 3, 8).reshape(-1, 3)
    faces = np.frombuffer(body, "<u4", nfo * 3, 8 + 12 * nv).reshape(-1, 3)
    [meshes] = [o for o in doc["obstacles"] if o["kind"] == "mesh"]
    assert nfo == meshes["triangles"] == 12
    np.testing.assert_allclose(vertices.min(axis=0), CRANE[0], atol=1e-5)
    np.testing.assert_allclose(vertices.max(axis=0), CRANE[1], atol=1e-5)
    assert len(np.unique(faces)) == nv == 8      # the box, facet for facet


def share(rgb: np.ndarray, test) -> float:
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    return float(test(r, g, b).mean())


@pytest.mark.slow
def test_viewer_colours_by_gsd_and_draws_the_world(embedded, browser, camera_plan):
    """The GSD colours and their legend, the ceiling, the take-off point, north, the scale bar,
    the obstacle and keep-out layers and each sortie's flight time."""
    import httpx

    ARTIFACTS.mkdir(exist_ok=True)
    plan = camera_plan
    with httpx.Client(base_url=embedded.url, timeout=60) as c:
        doc = c.get(plan["links"]["plan"]).raise_for_status().json()
        gsd = c.get(plan["links"]["gsd"]).raise_for_status().json()
    page, problems = open_page(browser, f"{embedded.url}{plan['links']['view']}")
    try:
        page.wait_for_selector("body[data-state=ready], body[data-state=error]", state="attached", timeout=60_000)
        assert page.get_attribute("body", "data-state") == "ready", page.inner_text("#panel")
        state = page.evaluate("""() => { const s = window.viewerState; return {layers: s.layers, colourBy: s.colourBy,
            ceiling: s.ceiling, takeoff: s.takeoff, north: s.north, scaleBar: s.scaleBar, labels: s.labels}; }""")
        assert {"mesh", "ground", "takeoff", "compass", "ceiling", "obstacles", "keep_out"} <= set(state["layers"])
        assert all(layer["visible"] for layer in state["layers"].values())
        assert state["ceiling"]["ceiling_z"] == plan["stats"]["ceiling"]["ceiling_z"]
        assert state["takeoff"] == doc["takeoff"]
        assert state["north"]["georeferenced"] is True and state["north"]["heading_deg"] == 30
        np.testing.assert_allclose(state["north"]["direction"], [-0.5, np.sqrt(3) / 2], atol=1e-12)
        labels = {item["kind"]: item["text"] for item in state["labels"]}
        assert labels["north"] == "N" and labels["scale"] == f"{state['scaleBar']['metres']} m"
        assert labels["ceiling"].startswith("ceiling 40.0 m above take-off") and labels["keep-out"] == "site office"
        assert page.locator(".label-ceiling").is_visible() and page.locator(".label-takeoff").is_visible()
        # each sortie's flight time, as the plan document has it
        rows = page.locator("#sorties tr[data-sortie]")
        assert rows.count() == len(doc["sorties"]) >= 1
        for s, row in zip(doc["sorties"], rows.all()):
            assert float(row.get_attribute("data-flight-time")) == s["flight_time_s"]

        assert state["colourBy"] == "coverage" and page.locator("#gsd-legend").is_hidden()
        by_coverage = np.asarray(Image.open(io.BytesIO(page.locator("#scene canvas").screenshot())).convert("RGB"))
        page.check("input[data-colour=gsd]")
        assert page.evaluate("window.viewerState.colourBy") == "gsd"
        legend = page.inner_text("#gsd-legend")
        assert "mm/px" in legend and "target 8 mm/px" in legend
        assert f"no qualifying photo ({gsd['facets'] - gsd['qualifying_facets']} facets)" in legend
        ticks = page.locator("#gsd-legend .ramp-ticks span").all_inner_texts()
        assert ticks == [f"{gsd['min_mm']:.1f}", f"{(gsd['min_mm'] + 8) / 2:.1f}", "8.0"]
        assert page.locator("#legend li[data-mode=coverage]").first.is_hidden()
        page.screenshot(path=str(ARTIFACTS / "viewer-gsd.png"))
        by_gsd = np.asarray(Image.open(io.BytesIO(page.locator("#scene canvas").screenshot())).convert("RGB"))
        green = lambda r, g, b: (g > r + 40) & (g > b + 40)              # noqa: E731  the covered colour
        purple = lambda r, g, b: (b > g + 60) & (b > 80) & (r < b + 40)  # noqa: E731  the ramp's fine end
        # how much of the frame the structure fills depends on the plan (the view frames the whole flight):
        # each mode's colour where the other has none, not a coverage figure
        assert share(by_coverage, green) > 0.005 and share(by_gsd, green) < 0.001
        assert share(by_gsd, purple) > 0.005 and share(by_coverage, purple) < 0.001
        # the same pixels elsewhere: only the structure changed colour
        assert (by_gsd != by_coverage).any(axis=2).mean() < 0.5

        page.uncheck("input[data-layer=ceiling]")
        assert page.evaluate("window.viewerState.layers.ceiling.visible") is False
        assert page.locator(".label-ceiling").is_hidden()
    finally:
        page.close()
    assert problems == []

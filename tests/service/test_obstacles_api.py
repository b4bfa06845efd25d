"""POST /plans with obstacle meshes (multipart field `obstacles`, repeatable; issue 13): stored with the
plan, planned around by a real worker, and refused at post time when broken (nothing stored)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from sqlalchemy import text

from storage import Database

from spiral_inspect.service_stack import wait_for_status

from .conftest import assert_error, mesh_path

pytestmark = pytest.mark.services

# beside Big Ben's south-east corner, across its spiral (the same box as tests/core/test_obstacles.py)
SCAFFOLD = ([16.0, -22.0, -54.2], [26.0, -12.0, -10.0])


def _box_stl(lo, hi) -> bytes:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))
    return box.export(file_type="stl")


def _post(client, obstacles, params=None):
    files = [("mesh", ("eth_bigben.stl", mesh_path("eth_bigben.stl").read_bytes(), "application/octet-stream"))]
    files += [("obstacles", (name, data, "application/octet-stream")) for name, data in obstacles]
    data = {"params": json.dumps(params)} if params is not None else {}
    return client.post("/plans", files=files, data=data)


def test_obstacle_meshes_are_stored_and_planned_around(stack, client):
    scaffold, crane = _box_stl(*SCAFFOLD), _box_stl([-30.0, -3.0, -54.2], [-26.0, 3.0, 20.0])
    r = _post(client, [("scaffold.stl", scaffold), ("crane.stl", crane)])
    assert r.status_code == 202, r.text
    done = wait_for_status(client, r.json()["id"])
    assert done["status"] == "succeeded", done
    doc = client.get(done["links"]["plan"]).raise_for_status().json()
    assert [(o["kind"], o["filename"]) for o in doc["obstacles"]] == [("mesh", "scaffold.stl"), ("mesh", "crane.stl")]
    assert done["stats"]["obstacles"] == 2
    # the resource links each obstacle mesh, in upload order, and the links serve them (a box: 12 triangles)
    assert done["links"]["obstacles"] == [f"/plans/{done['id']}/obstacles/{k}.bin" for k in (0, 1)]
    for url in done["links"]["obstacles"]:
        vertices, faces = struct.unpack("<II", client.get(url).raise_for_status().content[:8])
        assert faces == 12 and vertices >= 8
    # the flown path keeps safe_distance from both boxes (a point-to-box distance, not the planner's)
    path = np.asarray(doc["path"], float)
    for lo, hi in (SCAFFOLD, ([-30.0, -3.0, -54.2], [-26.0, 3.0, 20.0])):
        gap = np.linalg.norm(np.maximum(0.0, np.maximum(np.asarray(lo) - path, path - np.asarray(hi))), axis=1)
        assert gap.min() >= doc["params"]["safe_distance"] - 1e-6
    # the same request with other obstacles is another plan (the Idempotency-Key is bound to them too)
    key = {"Idempotency-Key": "obstacles-1"}
    files = [("mesh", ("eth_bigben.stl", mesh_path("eth_bigben.stl").read_bytes(), "application/octet-stream")),
             ("obstacles", ("scaffold.stl", scaffold, "application/octet-stream"))]
    assert client.post("/plans", files=files, headers=key).status_code == 202
    files[1] = ("obstacles", ("crane.stl", crane, "application/octet-stream"))
    assert_error(client.post("/plans", files=files, headers=key), 422, "idempotency_key_reused")


def test_obstacles_rows_go_with_their_plan(distributed, api):
    r = _post(api, [("scaffold.stl", _box_stl(*SCAFFOLD))], {"view_distance": 20})
    assert r.status_code == 202, r.text
    plan_id = r.json()["id"]
    db = Database(distributed.env["DATABASE_URL"])
    with db.read() as conn:
        rows = conn.execute(text("SELECT position, filename, triangles FROM obstacles WHERE plan_id = :p"),
                            {"p": plan_id}).all()
    assert [tuple(x) for x in rows] == [(0, "scaffold.stl", 12)]
    wait_for_status(api, plan_id)
    assert api.delete(f"/plans/{plan_id}").status_code == 204
    with db.read() as conn:
        left = conn.execute(text("SELECT count(*) FROM obstacles WHERE plan_id = :p"), {"p": plan_id}).scalar()
    assert left == 0


def test_bad_obstacle_is_refused_at_post_time(api):
    before = len(api.get("/plans", params={"limit": 100}).json()["items"])
    error = assert_error(_post(api, [("ok.stl", _box_stl(*SCAFFOLD)), ("tree.obj", b"v 0 0 0\nf 1 2 3\n")]), 422)
    assert error["message"].startswith("obstacle 2 (tree.obj)") and error["details"]["obstacle"] == 1
    files = [("mesh", ("eth_bigben.stl", mesh_path("eth_bigben.stl").read_bytes(), "application/octet-stream"))]
    assert_error(api.post("/plans", files=files, data={"obstacles": "not a file"}), 422, "obstacle_not_a_file")
    assert len(api.get("/plans", params={"limit": 100}).json()["items"]) == before

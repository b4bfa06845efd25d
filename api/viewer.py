"""The plan viewer: the pages (plan list, 3-D view), the data they draw (processed mesh, per-facet
coverage) and the server-side PNG preview. Registered by api.app.create_app."""

from __future__ import annotations

import base64
import json
import struct
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from fastapi import Depends, FastAPI, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles
from sqlalchemy import select

from planner_core import PlanParams, load_mesh
from storage import MeshRow, PlanRow, ResultRow, unpack_facets
from .auth import Caller

from . import schemas
from .errors import ApiError
from .render import encode_png, render_plan

STATIC = Path(__file__).resolve().parent / "static"
MESH_CACHE_SIZE = 8      # processed meshes kept per API process (a 35k-triangle mesh is about 1 MB)

MESH_FORMAT = ("Little-endian binary buffers: uint32 vertex count V, uint32 facet count F, then V x 3 float32 "
               "vertex positions (metres, z up), then F x 3 uint32 vertex indices. The facets are the mesh "
               "as the planner loaded it (after units, scale and up axis), in the order of `/coverage`.")


@dataclass(frozen=True)
class Surface:
    vertices: np.ndarray     # (V, 3) float64
    faces: np.ndarray        # (F, 3) int64
    normals: np.ndarray      # (F, 3)


class SurfaceCache:
    """The loaded mesh of recent plans: loading runs the planner's loader (0.3 s for 35k triangles),
    and the page and the preview of one plan ask for it one after the other."""

    def __init__(self, size: int):
        self.size, self.items, self.lock = size, OrderedDict(), threading.Lock()

    def get(self, key: tuple, load: Callable[[], Surface]) -> Surface:
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        value = load()
        with self.lock:
            self.items[key] = value
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return value


def install_viewer(app: FastAPI, db: Callable, owner: Callable, require_succeeded: Callable, errors: dict) -> None:
    cache = SurfaceCache(MESH_CACHE_SIZE)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    def surface(s, plan_id: str) -> Surface:
        """The plan's mesh as the worker's planner_core.plan loaded it: same bytes, params and filename."""
        row = s.execute(select(MeshRow.sha256, MeshRow.filename, PlanRow.params)
                        .join(PlanRow, PlanRow.id == MeshRow.plan_id).where(MeshRow.plan_id == plan_id)).one()

        def load() -> Surface:
            content = s.execute(select(MeshRow.content).where(MeshRow.plan_id == plan_id)).scalar_one()
            mesh = load_mesh(content, PlanParams(**row.params), row.filename).surface
            return Surface(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                           np.asarray(mesh.face_normals, np.float64))

        return cache.get((row.sha256, row.filename, json.dumps(row.params, sort_keys=True)), load)

    @app.get("/", tags=["viewer"], summary="The plan list page (HTML)", response_class=FileResponse)
    def plans_page():
        return FileResponse(STATIC / "plans.html", media_type="text/html")

    # the page is a shell with no plan data: it fetches the plan with the caller's API key, so opening
    # the link needs no key and shows nothing of a plan it may not read
    @app.get("/plans/{plan_id}/view", tags=["viewer"], summary="The interactive 3-D plan viewer (HTML)",
             response_class=FileResponse)
    def view_page(plan_id: str):
        return FileResponse(STATIC / "view.html", media_type="text/html")

    @app.get("/plans/{plan_id}/mesh.bin", tags=["viewer"], summary="The processed mesh as binary buffers",
             description=MESH_FORMAT,
             responses={200: {"content": {"application/octet-stream": {"schema": {"type": "string",
                                                                                   "format": "binary"}}},
                              "description": MESH_FORMAT}, **errors})
    def get_mesh(plan_id: str, who: Caller = Depends(owner)):
        with db().read() as s:
            require_succeeded(s, plan_id, who)
            surf = surface(s, plan_id)
        body = (struct.pack("<II", len(surf.vertices), len(surf.faces)) + surf.vertices.astype("<f4").tobytes()
                + surf.faces.astype("<u4").tobytes())
        return Response(body, media_type="application/octet-stream",
                        headers={"Cache-Control": "private, max-age=3600"})

    @app.get("/plans/{plan_id}/coverage", tags=["viewer"], summary="Per-facet coverage as a bitset",
             responses={200: {"model": schemas.Coverage}, **errors})
    def get_coverage(plan_id: str, who: Caller = Depends(owner)):
        with db().read() as s:
            require_succeeded(s, plan_id, who)
            row = s.execute(select(ResultRow.facet_covered, MeshRow.triangles)
                            .join(MeshRow, MeshRow.plan_id == ResultRow.plan_id)
                            .where(ResultRow.plan_id == plan_id)).one()
        if row.facet_covered is None:
            raise ApiError(404, "coverage_not_stored", "this plan was stored before per-facet coverage was kept; "
                           "plan it again to view its coverage", {"id": plan_id})
        covered = unpack_facets(row.facet_covered, row.triangles)
        return {"facets": row.triangles, "covered_facets": int(covered.sum()), "encoding": "bitset-lsb0-base64",
                "bits": base64.b64encode(row.facet_covered).decode()}

    @app.get("/plans/{plan_id}/preview.png", tags=["viewer"], summary="A PNG of the plan from a fixed oblique view",
             description="Rendered on the server without a display: facets green (covered) or red (uncovered), "
                         "the skeleton, the path coloured by sortie, viewpoints yellow, detour points orange.",
             responses={200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
                              "description": "The preview image."}, **errors})
    async def get_preview(plan_id: str, who: Caller = Depends(owner),
                          width: int = Query(800, ge=64, le=2048, description="Image width, pixels."),
                          height: int = Query(600, ge=64, le=2048, description="Image height, pixels.")):
        return await run_in_threadpool(preview, plan_id, who, width, height)

    def preview(plan_id: str, who: Caller, width: int, height: int) -> Response:
        with db().read() as s:
            require_succeeded(s, plan_id, who)
            surf = surface(s, plan_id)
            # the stored coverage and the plan document in one query
            bits, document = s.execute(select(ResultRow.facet_covered, ResultRow.document)
                                       .where(ResultRow.plan_id == plan_id)).one()
        covered = None if bits is None else unpack_facets(bits, len(surf.faces))
        image = render_plan(surf.vertices, surf.faces, surf.normals, covered, document, width, height)
        return Response(encode_png(image), media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})

"""Response bodies (for the OpenAPI document; the planner's PlanParams is the request's params model)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from storage import PlanStatus

PLAN_EXAMPLE = {
    "id": "3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11",
    "status": PlanStatus.SUCCEEDED.value,
    "progress": {"stage": "done", "percent": 100.0},
    "created_at": "2026-12-13T09:30:00.120000Z",
    "started_at": "2026-12-13T09:30:00.180000Z",
    "finished_at": "2026-12-13T09:30:02.410000Z",
    "params": {"units": "m", "view_distance": 20.0, "safe_distance": 2.0},
    "mesh": {"filename": "eth_bigben.stl", "bytes": 26384,
             "sha256": "9b1e5c0f3e2f4a1d8c7b6a5f4e3d2c1b0a9f8e7d6c5b4a3f2e1d0c9b8a7f6e5d", "triangles": 526},
    "stats": {"viewpoints": 15, "path_length": 479.8, "coverage": 1.0, "coverage_area": 1.0},
    "error": None,
    "links": {"self": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11",
              "plan": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/plan",
              "view": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/view",
              "preview": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/preview.png",
              "mesh": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/mesh.bin",
              "coverage": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/coverage", "gsd": None,
              "exports": {"json": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/exports/json",
                          "csv": "/plans/3f0c9a52-6a4e-4d0e-9a55-0c1a3c7e2b11/exports/csv"}},
    "webhook": {"url": "https://hooks.example.org/spiral", "delivered": True,
                "attempts": [{"at": "2026-12-13T09:30:02.600000Z", "status": 200}]},
}


class ErrorBody(BaseModel):
    code: str = Field(description="Stable machine code, e.g. plan_not_found, invalid_params, mesh_truncated.")
    message: str = Field(description="What went wrong and what to change, for people.")
    details: Any = Field(None, description="Further facts: the offending fields, limits, status.")


class ErrorResponse(BaseModel):
    error: ErrorBody
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"error": {"code": "invalid_params", "message": "invalid value for params.view_distance",
                   "details": [{"field": "params.view_distance", "message": "Input should be greater than 0",
                                "type": "greater_than"}]}}]})


class Progress(BaseModel):
    stage: str = Field(description="Planner stage being run (queued, starting, ..., done).")
    percent: float = Field(ge=0, le=100)


class MeshInfo(BaseModel):
    filename: str
    bytes: int
    sha256: str
    triangles: int


class PlanLinks(BaseModel):
    self: str
    plan: str = Field(description="The plan document (spiral-inspect/plan@1), once succeeded.")
    view: str = Field(description="The interactive 3-D viewer page (HTML); shows progress until succeeded.")
    preview: str = Field(description="A PNG of the plan, once succeeded.")
    mesh: str = Field(description="The processed mesh as binary buffers (mesh.bin), once succeeded.")
    coverage: str | None = Field(None, description="Per-facet coverage bits, once succeeded; null for plans "
                                 "stored before coverage was kept (revision 0002_facet_coverage).")
    gsd: str | None = Field(None, description="The finest GSD per facet, once succeeded; null in the paper's mode "
                            "(no `camera`) and for plans stored before revision 0007_facet_gsd.")
    obstacles: list[str] = Field(default_factory=list, description="The obstacle meshes uploaded with the plan "
                                 "(multipart `obstacles`, in upload order) as binary buffers in the structure's frame, "
                                 "once succeeded.")
    exports: dict[str, str] = Field(description="format -> URL of each stored export (empty until succeeded).")


class WebhookAttempt(BaseModel):
    at: datetime
    status: int | None = Field(None, description="The receiver's HTTP status; a 2xx is a delivery.")
    error: str | None = Field(None, description="Why there was no answer (connection refused, timeout, refused URL).")


class Webhook(BaseModel):
    url: str
    attempts: list[WebhookAttempt] = Field(description="Deliveries tried so far, oldest first.")
    delivered: bool = Field(description="A delivery was answered with a 2xx.")


class PlanResource(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [PLAN_EXAMPLE]})

    id: str
    status: PlanStatus
    progress: Progress
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    params: dict[str, Any] = Field(description="The validated planner parameters (PlanParams), defaults filled in.")
    mesh: MeshInfo
    stats: dict[str, Any] | None = Field(description="Planner statistics, when succeeded.")
    error: ErrorBody | None = Field(description="Why the plan failed, when failed.")
    links: PlanLinks
    exports: dict[str, dict[str, Any]] = Field(default_factory=dict, description=(
        "format -> {available: true, url} or {available: false, code, message}: every export format of a "
        "succeeded plan, with the reason for each one it cannot give (empty until succeeded)."))
    webhook: Webhook | None = Field(None, description="The webhook given at POST and its deliveries; null without.")


class PlanPage(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"items": [PLAN_EXAMPLE], "next_cursor": "WyIyMDI2LTEyLTEzVDA5OjMwOjAwLjEyWiIsICIzZjBjIl0",
         "links": {"next": "/plans?limit=1&cursor=WyIyMDI2LTEyLTEzVDA5OjMwOjAwLjEyWiIsICIzZjBjIl0"}}]})

    items: list[PlanResource] = Field(description="Newest first.")
    next_cursor: str | None = Field(description="Pass as `cursor` for the next page; null on the last page.")
    links: dict[str, str | None]


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Ready(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"status": "ready",
                                                               "checks": {"database": "ok", "broker": "ok"}}]})
    status: Literal["ready"] = "ready"
    checks: dict[str, str]
    geo_exports: "GeoExports | None" = None


class GeoExports(BaseModel):
    available: bool = Field(description="Whether this host can make the geo-referenced exports (the EGM96 grid).")
    grid: str | None = Field(None, description="The EGM96 grid file used.")
    code: str | None = Field(None, description="Why not, when not available.")
    message: str | None = None


class FormatInfo(BaseModel):
    media_type: str
    extension: str
    needs_origin: bool


class CameraInfo(BaseModel):
    sensor_width_mm: float
    sensor_height_mm: float
    focal_length_mm: float
    image_width_px: int
    image_height_px: int
    hfov_deg: float
    vfov_deg: float


class Info(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "version": "0.1.0", "schema": "spiral-inspect/plan@1",
        "limits": {"max_upload_bytes": 67108864, "max_triangles": 1000000},
        "formats": {"plan": {"media_type": "application/json", "extension": "json", "needs_origin": False},
                    "csv": {"media_type": "text/csv", "extension": "csv", "needs_origin": False}}}]})
    version: str
    schema_: str = Field(alias="schema", description="Plan document schema the service produces.")
    limits: dict[str, int]
    formats: dict[str, FormatInfo]
    cameras: dict[str, CameraInfo] = Field(description="Camera presets `params.camera` may name.")
    geo_exports: GeoExports


class Coverage(BaseModel):
    facets: int = Field(description="Facets of the processed mesh (those of `/mesh.bin`, same order).")
    covered_facets: int = Field(description="How many of them a viewpoint of the plan sees.")
    encoding: Literal["bitset-lsb0-base64"] = Field(
        description="`bits` is base64 of ceil(facets / 8) bytes; facet i is bit i % 8 (least significant first) "
                    "of byte i // 8, 1 = covered.")
    bits: str
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"facets": 10, "covered_facets": 8, "encoding": "bitset-lsb0-base64", "bits": "3wE="}]})


class FacetGsd(BaseModel):
    facets: int = Field(description="Facets of the processed mesh (those of `/mesh.bin`, same order).")
    qualifying_facets: int = Field(description="How many of them at least one qualifying photo sees (finite values).")
    unit: Literal["mm/px"] = "mm/px"
    encoding: Literal["float16-le-base64"] = Field(
        description="`values` is base64 of facets x 2 bytes: per facet the finest ground sampling distance of the "
                    "plan's qualifying photos of it, an IEEE 754 half float, little-endian; +Infinity where none "
                    "qualifies (out of frame, range, resolution or incidence, or hidden).")
    gsd_mm: float | None = Field(description="The plan's target: the coarsest GSD that counts (params.gsd_mm), "
                                 "mm/px; null when the plan set none.")
    min_mm: float | None = Field(description="The finest value over the facets, mm/px; null when none qualifies.")
    max_mm: float | None = Field(description="The coarsest finite value, mm/px; null when none qualifies.")
    values: str
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"facets": 3, "qualifying_facets": 2, "unit": "mm/px", "encoding": "float16-le-base64", "gsd_mm": 8.0,
         "min_mm": 4.8203125, "max_mm": 6.140625, "values": "0kQkRgB8"}]})


# --- OpenAPI fragments the routes share

# the error statuses the routes document, each with the one error body
ERRORS = {s: {"model": ErrorResponse} for s in (400, 401, 404, 409, 413, 415, 422, 429, 503)}

POST_BODY = {
    "required": True,
    "content": {"multipart/form-data": {
        "schema": {"type": "object", "required": ["mesh"], "properties": {
            "mesh": {"type": "string", "format": "binary",
                     "description": "The structure: STL, OBJ, PLY, OFF, GLB or glTF."},
            "params": {"type": "string", "contentMediaType": "application/json",
                       "contentSchema": {"$ref": "#/components/schemas/PlanParams"},
                       "description": "JSON object of planner parameters (PlanParams); every field optional, "
                                      "unknown fields rejected.",
                       "example": '{"view_distance": 15, "safe_distance": 3, "units": "m"}'},
            "webhook": {"type": "string", "format": "uri", "maxLength": 2048,
                        "description": "http(s) URL the plan resource is POSTed to when the plan ends, signed "
                                       "(X-Spiral-Signature: sha256=<HMAC-SHA256 of the body>); its host must resolve "
                                       "to public addresses only (or networks the deployment allows)."},
            "obstacles": {"type": "array", "items": {"type": "string", "format": "binary"}, "maxItems": 32,
                          "description": "Obstacle meshes around the structure (other buildings, trees, cranes), "
                                         "repeatable, in the mesh's frame and units: kept safe_distance from and in "
                                         "the camera's way, never inspected. Counted with the mesh against the "
                                         "upload limit."}}},
        "encoding": {"params": {"contentType": "application/json"}},
    }},
}

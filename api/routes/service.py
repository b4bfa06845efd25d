"""The service's own endpoints, which need no key: liveness, readiness, version and limits, and the
OpenAPI document (with the planner's parameter model in it)."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse

from planner_core import SCHEMA, PlanParams

from .. import schemas
from ..deps import DatabaseDep, QueueDep, SettingsDep
from ..errors import error_response
from ..exports_status import geo_exports_status
from ..viewer import STATIC

router = APIRouter(tags=["service"])


def software_version() -> str:
    try:
        return version("spiral-inspect")
    except PackageNotFoundError:
        return "0+unknown"


@router.get("/health", summary="Liveness", response_model=schemas.Health)
def health():
    return {"status": "ok"}


@router.get("/ready", summary="Database and broker reachable",
            responses={200: {"model": schemas.Ready}, 503: {"model": schemas.ErrorResponse}})
def ready(db: DatabaseDep, queue: QueueDep):
    checks = {}
    for name, check in (("database", db.check_schema), ("broker", queue.ping)):
        try:
            check()
            checks[name] = "ok"
        except Exception as exc:
            checks[name] = f"unavailable: {exc.__class__.__name__}: {str(exc)[:200]}"
    if all(v == "ok" for v in checks.values()):
        # geo exports are optional: said, not a reason to be unready
        return {"status": "ready", "checks": checks, "geo_exports": geo_exports_status()}
    down = [k for k, v in checks.items() if v != "ok"]
    return error_response(503, "not_ready", f"unreachable: {', '.join(down)}", checks, {"Retry-After": "5"})


@router.get("/info", summary="Version, limits, export formats and camera presets", response_model=schemas.Info,
            response_model_by_alias=True)
def info(settings: SettingsDep):
    from planner_core.camera import PRESETS
    from planner_core.exports import FORMATS

    return {"version": software_version(), "schema": SCHEMA,
            "cameras": {name: {**cam.model_dump(), "hfov_deg": round(cam.hfov_deg, 2), "vfov_deg": round(cam.vfov_deg, 2)}
                        for name, cam in PRESETS.items()},
            "limits": {"max_upload_bytes": settings.max_upload_bytes, "max_triangles": settings.max_triangles},
            "formats": {name: {"media_type": e.media_type, "extension": e.extension,
                               "needs_origin": bool(e.needs_origin)} for name, e in FORMATS.items()},
            "geo_exports": geo_exports_status()}


@router.get("/docs", include_in_schema=False)
def docs_page():
    """Swagger UI from this service's own files: the docs work without reaching any other host."""
    return FileResponse(STATIC / "docs.html", media_type="text/html")


def openapi_document(app: FastAPI) -> dict:
    """The OpenAPI document, built once: FastAPI's, with PlanParams (the `params` field's JSON) added."""
    if app.openapi_schema is None:
        from fastapi.openapi.utils import get_openapi

        from .plans import poll_documentation

        doc = get_openapi(title=app.title, version=app.version, description=app.description,
                          routes=[*app.routes, *poll_documentation.routes])
        components = doc.setdefault("components", {}).setdefault("schemas", {})
        params_schema = PlanParams.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(params_schema.pop("$defs", {}))
        params_schema["examples"] = [{"view_distance": 15, "safe_distance": 3}]
        components["PlanParams"] = params_schema
        app.openapi_schema = doc
    return app.openapi_schema

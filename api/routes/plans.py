"""/plans: submit a mesh, poll a plan, fetch its document and exports, list and delete (api/plans.py does
the work)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import JSONResponse, Response
from sqlalchemy import select

from storage import ExportRow, PlanStatus, ResultRow

from .. import plans, schemas
from ..deps import CallerDep, DatabaseDep, MeshCheckerDep, QueueDep, SettingsDep, current_caller
from ..exports_status import missing_export_error
from ..schemas import ERRORS, POST_BODY
from ..upload import read_request_upload

router = APIRouter(prefix="/plans", tags=["plans"])


def accepted(resource: dict, replayed: bool) -> JSONResponse:
    headers = {"Location": resource["links"]["self"]}
    if replayed:
        headers["Idempotent-Replayed"] = "true"
    return JSONResponse(resource, status_code=202, headers=headers)


@router.post("", status_code=202, summary="Submit a mesh for planning", openapi_extra={"requestBody": POST_BODY},
             responses={202: {"model": schemas.PlanResource, "description": "Queued; poll `Location`.",
                              "headers": {"Location": {"schema": {"type": "string"}}}}, **ERRORS})
async def post_plan(request: Request, who: CallerDep, db: DatabaseDep, queue: QueueDep, checker: MeshCheckerDep,
                    settings: SettingsDep, idempotency_key: Annotated[str | None, Header(include_in_schema=False)] = None):
    upload = await read_request_upload(request, settings.max_upload_bytes)
    try:
        resource, replayed = await plans.create_plan(db, queue, checker, settings, upload, who, idempotency_key)
    finally:
        upload.close()
    return accepted(resource, replayed)


def matches(if_none_match: str | None, etag: str) -> bool:
    """Whether an If-None-Match header names `etag` (weak comparison, as RFC 9110 asks for GET)."""
    if not if_none_match:
        return False
    tags = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
    return "*" in tags or etag in tags


async def poll_plan(request: Request) -> Response:
    """GET /plans/<id>: a plan's status, progress and links, with its ETag (If-None-Match: 304, no body).

    What integrators poll, so it is a plain Starlette route: FastAPI's parameter and dependency handling
    would cost more than the answer. The same caller, errors and security headers as every route."""
    who = await current_caller(request)
    state = request.app.state
    resource = await plans.poll_resource(state.db, state.resource_cache, request.path_params["plan_id"], who)
    if matches(request.headers.get("if-none-match"), resource.etag):
        return Response(status_code=304, headers={"ETag": resource.etag})
    return Response(resource.body, media_type="application/json", headers={"ETag": resource.etag})


router.add_route(router.prefix + "/{plan_id}", poll_plan, methods=["GET"], include_in_schema=False)

# poll_plan as the OpenAPI document shows it (routes/service.py's openapi_document adds it): declared,
# never mounted
poll_documentation = APIRouter(prefix="/plans", tags=["plans"])


@poll_documentation.get(
    "/{plan_id}", summary="A plan's status, progress and links",
    description="With `If-None-Match` naming the `ETag` of an earlier answer: 304 and no body while the plan is "
                "unchanged, a cheap poll.",
    responses={200: {"model": schemas.PlanResource, "headers": {"ETag": {"schema": {"type": "string"}}}},
               304: {"description": "Unchanged since the answer with this ETag."}, **ERRORS})
def get_plan(plan_id: str, who: CallerDep, if_none_match: Annotated[str | None, Header()] = None):
    raise NotImplementedError("documentation only: poll_plan serves this route")


@router.get("/{plan_id}/plan", summary="The plan document (spiral-inspect/plan@1)",
            responses={200: {"content": {"application/json": {}}, "description": "The plan document, as the CLI "
                             "writes it."}, **ERRORS})
def get_plan_document(plan_id: str, who: CallerDep, db: DatabaseDep):
    with db.read() as conn:
        plans.require_succeeded(conn, plan_id, who)
        document = conn.execute(select(ResultRow.document).where(ResultRow.plan_id == plan_id)).scalar_one()
    return JSONResponse(document)


@router.get("/{plan_id}/exports/{export_format}", summary="A stored export file",
            responses={200: {"content": {"application/octet-stream": {}}}, **ERRORS})
def get_export(plan_id: str, export_format: str, who: CallerDep, db: DatabaseDep):
    with db.read() as conn:
        plans.require_succeeded(conn, plan_id, who)
        row = conn.execute(select(ExportRow.content, ExportRow.media_type, ExportRow.filename)
                           .where(ExportRow.plan_id == plan_id, ExportRow.format == export_format)).first()
        if row is None:
            stored = list(conn.execute(select(ExportRow.format).where(ExportRow.plan_id == plan_id)).scalars())
            stats = conn.execute(select(ResultRow.stats).where(ResultRow.plan_id == plan_id)).scalar_one_or_none()
            raise missing_export_error(export_format, stats, stored)
    return Response(row.content, media_type=row.media_type,
                    headers={"Content-Disposition": f'attachment; filename="{row.filename}"'})


@router.get("", summary="Plans, newest first", responses={200: {"model": schemas.PlanPage}, **ERRORS})
def list_plans(who: CallerDep, db: DatabaseDep,
               limit: Annotated[int, Query(ge=1, le=100, description="Page size.")] = 20,
               cursor: Annotated[str | None, Query(description="`next_cursor` of the previous page.")] = None,
               status: Annotated[PlanStatus | None, Query(description="Only plans in this status.")] = None):
    return JSONResponse(plans.list_plans(db, who, limit, cursor, status))


@router.delete("/{plan_id}", status_code=204, summary="Cancel (if queued or running) and delete", responses=ERRORS)
def delete_plan(plan_id: str, who: CallerDep, db: DatabaseDep):
    plans.delete_plan(db, who, plan_id)
    return Response(status_code=204)

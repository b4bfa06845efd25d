"""The plan resource: what GET /plans/<id> answers and what a webhook delivery POSTs. Built here, in the
layer the API and the worker share, so both send the same document."""

from __future__ import annotations

import functools
import json
from datetime import datetime, timezone

from sqlalchemy import bindparam, func, select

from .models import ExportRow, MeshRow, ObstacleRow, PlanRow, PlanStatus, ResultRow, as_utc


def iso(dt: datetime | None) -> str | None:
    if dt is None:
        return None
    return as_utc(dt).astimezone(timezone.utc).isoformat().replace("+00:00", "Z")


def plan_resource(plan, mesh, stats: dict | None, formats: list[str], coverage_stored: bool = False,
                  gsd_stored: bool = False, obstacle_meshes: int = 0) -> dict:
    """What GET /plans/<id> answers, from a plan row and its mesh row (or one joined row as both)."""
    base = f"/plans/{plan.id}"
    done = plan.status == PlanStatus.SUCCEEDED
    return {
        "id": plan.id,
        "status": plan.status,
        "progress": {"stage": plan.progress_stage, "percent": plan.progress_percent},
        "created_at": iso(plan.created_at),
        "started_at": iso(plan.started_at),
        "finished_at": iso(plan.finished_at),
        "params": plan.params,
        "mesh": {"filename": mesh.filename, "bytes": mesh.size_bytes, "sha256": mesh.sha256,
                 "triangles": mesh.triangles},
        "stats": stats if done else None,
        "error": plan.error if plan.status == PlanStatus.FAILED else None,
        "links": {"self": base, "plan": f"{base}/plan", "view": f"{base}/view", "preview": f"{base}/preview.png",
                  "mesh": f"{base}/mesh.bin",
                  # linked only where stored, so a client (the viewer page) never asks for what is not there
                  "coverage": f"{base}/coverage" if done and coverage_stored else None,
                  "gsd": f"{base}/gsd" if done and gsd_stored else None,
                  # the obstacle meshes uploaded with the plan, in upload order, in the structure's frame
                  "obstacles": [f"{base}/obstacles/{k}.bin" for k in range(obstacle_meshes)] if done else [],
                  # a rerun keeps the earlier result until it stores its own: show exports of succeeded plans only
                  "exports": {f: f"{base}/exports/{f}" for f in sorted(formats)} if done else {}},
        # every export format: its URL, or why the plan cannot give it
        "exports": export_entries(stats, formats, base) if done else {},
        "webhook": webhook_resource(plan),
    }


def export_entries(stats: dict | None, stored: list[str], base: str) -> dict:
    """{format: {available: true, url} | {available: false, code, message}} of a succeeded plan."""
    out = {f: {"available": True, "url": f"{base}/exports/{f}"} for f in sorted(stored)}
    for f, reason in sorted(((stats or {}).get("exports_unavailable") or {}).items()):
        if f not in out:
            out[f] = {"available": False, "code": reason.get("code"), "message": reason.get("message")}
    return out


def webhook_resource(plan) -> dict | None:
    """The plan's webhook and its delivery so far (worker/webhooks.py), or None."""
    if plan.webhook_url is None:
        return None
    return {"url": plan.webhook_url, "attempts": plan.webhook_attempts or [],
            "delivered": plan.webhook_state == "delivered"}


# the columns a plan resource shows: plain rows (no ORM objects) and never the stored mesh or document,
# since polling is the hot path
RESOURCE_COLUMNS = (PlanRow.id, PlanRow.status, PlanRow.progress_stage, PlanRow.progress_percent, PlanRow.created_at,
                    PlanRow.started_at, PlanRow.finished_at, PlanRow.params, PlanRow.error, MeshRow.filename,
                    MeshRow.size_bytes, MeshRow.sha256, MeshRow.triangles, ResultRow.stats,
                    ResultRow.facet_covered.is_not(None).label("coverage_stored"),
                    ResultRow.facet_gsd_mm.is_not(None).label("gsd_stored"), PlanRow.webhook_url,
                    PlanRow.webhook_state, PlanRow.webhook_attempts)
# the stored export formats of a plan as "csv,json,...", in the same query (one round trip per poll)
EXPORT_FORMATS = (select(func.aggregate_strings(ExportRow.format, ",")).where(ExportRow.plan_id == PlanRow.id)
                  .scalar_subquery().label("export_formats"))
OBSTACLE_MESHES = (select(func.count()).where(ObstacleRow.plan_id == PlanRow.id).scalar_subquery()
                   .label("obstacle_meshes"))
RESOURCES = (select(*RESOURCE_COLUMNS, EXPORT_FORMATS, OBSTACLE_MESHES).join(MeshRow, MeshRow.plan_id == PlanRow.id)
             .outerjoin(ResultRow, ResultRow.plan_id == PlanRow.id))
# built once: polling one plan is the hot path, and building a statement costs more than running it
ONE_RESOURCE = RESOURCES.where(PlanRow.id == bindparam("plan_id"), PlanRow.owner == bindparam("owner"))
ANY_RESOURCE = RESOURCES.where(PlanRow.id == bindparam("plan_id"))      # for admin keys


def load_resources(conn, query, **params) -> list[dict]:
    """Plan resources of `query` (RESOURCES refined)."""
    return [row_resource(r) for r in conn.execute(query, params)]


def row_resource(r) -> dict:
    """The resource of one row of RESOURCES."""
    return plan_resource(r, r, r.stats, r.export_formats.split(",") if r.export_formats else [], bool(r.coverage_stored),
                         bool(r.gsd_stored), r.obstacle_meshes)


# a plan's version: what a cached resource of a finished plan is checked against. The worker writes the
# result with the status and finished_at, the webhook's deliveries come after it, and a result may be
# stored without its coverage (before revision 0002, or by hand). Primary-key lookups, for one owner or any.
VERSION = (select(PlanRow.status, PlanRow.finished_at, ResultRow.facet_covered.is_not(None).label("coverage_stored"),
                  PlanRow.webhook_state, PlanRow.webhook_attempts)
           .outerjoin(ResultRow, ResultRow.plan_id == PlanRow.id))
ONE_VERSION = VERSION.where(PlanRow.id == bindparam("plan_id"), PlanRow.owner == bindparam("owner"))
ANY_VERSION = VERSION.where(PlanRow.id == bindparam("plan_id"))


@functools.cache
def _driver_sql(dialect, owned: bool) -> tuple[str, tuple[str, ...] | None]:
    """VERSION compiled once for an engine's dialect: its SQL and, for positional parameter styles, the
    parameter names in order."""
    compiled = (ONE_VERSION if owned else ANY_VERSION).compile(dialect=dialect)
    return compiled.string, (tuple(compiled.positiontup) if compiled.positiontup else None)


def read_version(conn, plan_id: str, owner: str | None) -> tuple | None:
    """The version of plan `plan_id` (of `owner`; None: of any owner) as the driver gives its columns (the
    first is the status), or None when there is no such plan. A cached poll's one query: run as driver SQL,
    since SQLAlchemy's per-execution parameter processing would cost more than the lookup itself."""
    sql, names = _driver_sql(conn.dialect, owner is not None)
    params = {"plan_id": plan_id, "owner": owner}
    row = conn.exec_driver_sql(sql, tuple(params[n] for n in names) if names else params).first()
    return None if row is None else tuple(row)


def load_resource(conn, plan_id: str) -> dict | None:
    """The resource of `plan_id` whoever owns it (for the worker's webhook delivery), or None."""
    found = load_resources(conn, ANY_RESOURCE, plan_id=plan_id)
    return found[0] if found else None

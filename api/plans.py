"""The plans: what the /plans routes do, in one place. The resource a client polls, the idempotent
create (a replay of an Idempotency-Key, the mesh check, the rows, the publish), one plan, a page of
plans and the delete. The routes (api/routes/plans.py) only translate HTTP to these calls."""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import uuid
from datetime import datetime

from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError
from sqlalchemy import and_, delete, func, or_, select, text, true
from sqlalchemy.exc import IntegrityError

from planner_core import PlanParams
from storage import (ACTIVE_STATUSES, FINISHED_STATUSES, Database, MeshRow, ObstacleRow, PlanRow, PlanStatus, Settings,
                     utcnow)
from storage.resources import (ANY_RESOURCE, ONE_RESOURCE, RESOURCES, load_resources, plan_resource, read_version,
                               row_resource)
from storage.webhooks import WebhookRefused, check_webhook_url, parse_networks

from .auth import Caller
from .errors import ApiError, field_errors, plan_not_found
from .meshcheck import MeshChecker
from .queue import PlanQueue
from .resource_cache import Rendered, ResourceCache
from .upload import PlanUpload

log = logging.getLogger("spiral_inspect.api")

MAX_IDEMPOTENCY_KEY = 255      # the column's length
QUOTA_RETRY_AFTER_S = 10


def scope(who: Caller):
    """The plans a caller may see: its owner's, or every plan for an admin key."""
    return true() if who.admin else PlanRow.owner == who.owner


def get_resource(conn, plan_id: str, who: Caller) -> dict:
    """The plan resource of `plan_id` as `who` may see it; 404 when it may not (or there is none)."""
    return row_resource(_resource_row(conn, plan_id, who))


def _resource_row(conn, plan_id: str, who: Caller):
    if who.admin:
        row = conn.execute(ANY_RESOURCE, {"plan_id": plan_id}).first()
    else:
        row = conn.execute(ONE_RESOURCE, {"plan_id": plan_id, "owner": who.owner}).first()
    if row is None:
        raise plan_not_found(plan_id)
    return row


def render_json(content) -> bytes:
    """JSON bytes as JSONResponse renders them."""
    return json.dumps(content, ensure_ascii=False, allow_nan=False, indent=None, separators=(",", ":")).encode()


async def poll_resource(db: Database, cache: ResourceCache, plan_id: str, who: Caller) -> Rendered:
    """GET /plans/<id>'s body and ETag. Polling is the service's hot path: on SQLite the reads are a local
    file's, cheaper than the hop to a thread, so they run on the event loop; PostgreSQL's go to the
    threadpool (a network round trip must not hold up the process's other requests)."""
    if db.is_sqlite:
        return resource_rendered(db, cache, plan_id, who)
    return await run_in_threadpool(resource_rendered, db, cache, plan_id, who)


def resource_rendered(db: Database, cache: ResourceCache, plan_id: str, who: Caller) -> Rendered:
    """The plan's version first (for `who`: the one query of a cached finished plan); the resource built
    only when the cache holds none of that version (api.resource_cache). A body cached is never older than
    the version it is kept with: the version is read before it."""
    with db.read() as conn:
        version = read_version(conn, plan_id, None if who.admin else who.owner)
        if version is None:
            raise plan_not_found(plan_id)
        finished = version[0] in FINISHED_STATUSES
        if finished and (hit := cache.get(plan_id, version)) is not None:
            return hit
        row = _resource_row(conn, plan_id, who)
    rendered = Rendered.of(render_json(row_resource(row)))
    if finished:
        cache.put(plan_id, version, rendered)
    return rendered


def require_succeeded(conn, plan_id: str, who: Caller) -> None:
    """404 unless `who` may see the plan, 409 unless it has succeeded (its result is there)."""
    status = conn.execute(select(PlanRow.status).where(PlanRow.id == plan_id, scope(who))).scalar()
    if status is None:
        raise plan_not_found(plan_id)
    if status != PlanStatus.SUCCEEDED:
        raise ApiError(409, "plan_not_ready", f"the plan is {status}, not succeeded", {"status": status})


# --- creating a plan

def parse_params(text: str | None, settings: Settings) -> PlanParams:
    """The `params` form field through THE parameter model (the CLI's); 422 names the field.
    `max_triangles` is capped by the service's MAX_TRIANGLES."""
    if text is None or not text.strip():
        params = PlanParams()
    else:
        params = _validate_params(_params_object(text))
    if params.max_triangles > settings.max_triangles:
        params = params.model_copy(update={"max_triangles": settings.max_triangles})
    return params


def _params_object(text: str) -> dict:
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ApiError(422, "invalid_params", f"`params` is not valid JSON: {exc.msg} at character {exc.pos}",
                       [{"field": "params", "message": exc.msg, "type": "json_invalid"}]) from None
    if not isinstance(raw, dict):
        raise ApiError(422, "invalid_params", "`params` must be a JSON object",
                       [{"field": "params", "message": "not an object", "type": "dict_type"}])
    return raw


def _validate_params(raw: dict) -> PlanParams:
    try:
        return PlanParams.model_validate(raw)
    except ValidationError as exc:
        details = field_errors(exc.errors(include_url=False), prefix=("params",))
        fields = ", ".join(d["field"] for d in details)
        raise ApiError(422, "invalid_params", f"invalid planner parameter(s): {fields}: "
                       + "; ".join(d["message"] for d in details), details) from None


def request_digest(mesh_sha256: str, filename: str, params: dict, obstacles: list | None = None,
                   webhook: str | None = None) -> str:
    """What an Idempotency-Key is bound to: the mesh, its name, the parameters, any obstacle meshes
    ([sha256, filename] each) and the webhook if any."""
    canon = json.dumps([mesh_sha256, filename, params] + ([obstacles] if obstacles else [])
                       + ([{"webhook": webhook}] if webhook else []), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()


def check_webhook(url: str | None, settings: Settings) -> None:
    """422 `invalid_webhook` naming the field unless `url` may be called (storage/webhooks.py: http(s),
    every address of its host public or allowed by WEBHOOK_ALLOWED_NETWORKS) and deliveries can be signed."""
    if url is None:
        return
    try:
        if not settings.webhook_secret:
            raise WebhookRefused("this deployment takes no webhooks (WEBHOOK_SECRET is not set)")
        check_webhook_url(url, parse_networks(settings.webhook_allowed_networks))
    except WebhookRefused as exc:
        raise ApiError(422, "invalid_webhook", f"`webhook` cannot be used: {exc}",
                       [{"field": "webhook", "message": str(exc)}]) from None


def active_plans(conn, owner: str) -> int:
    """How many plans of `owner` are queued or running."""
    return conn.execute(select(func.count()).select_from(PlanRow)
                        .where(PlanRow.owner == owner, PlanRow.status.in_(ACTIVE_STATUSES))).scalar_one()


def check_quota(conn, owner: str, quota: int) -> None:
    """429 quota_exceeded when `owner` already has `quota` plans queued or running (0: no quota)."""
    if quota and active_plans(conn, owner) >= quota:
        raise ApiError(429, "quota_exceeded", f"this owner already has {quota} plans queued or running, its quota; "
                       "try again when one has finished", {"quota": quota, "owner": owner},
                       headers={"Retry-After": str(QUOTA_RETRY_AFTER_S)})


def quota_precheck(db: Database, owner: str, quota: int) -> None:
    if quota:
        with db.read() as conn:
            check_quota(conn, owner, quota)


async def create_plan(db: Database, queue: PlanQueue, checker: MeshChecker, settings: Settings, upload: PlanUpload,
                      who: Caller, idempotency_key: str | None) -> tuple[dict, bool]:
    """Check, store and queue an uploaded plan; (its resource, whether it replays an earlier request).
    The same Idempotency-Key with the same request gives back the plan it made; with another, 422.
    Past the owner's quota of queued and running plans, 429."""
    params = parse_params(upload.params_text, settings)
    params_doc = params.model_dump(mode="json")
    mesh_sha = upload.mesh.sha256.hexdigest()
    obstacle_shas = [spool.sha256.hexdigest() for spool, _ in upload.obstacles]
    digest = request_digest(mesh_sha, upload.mesh_filename, params_doc,
                            [[sha, name] for sha, (_, name) in zip(obstacle_shas, upload.obstacles)], upload.webhook)
    key = idempotency_key or None
    if key is not None and len(key) > MAX_IDEMPOTENCY_KEY:
        raise ApiError(422, "invalid_idempotency_key",
                       f"the Idempotency-Key is longer than {MAX_IDEMPOTENCY_KEY} characters")
    if key:
        replay = await run_in_threadpool(find_replay, db, who, key, digest)
        if replay:
            return replay, True
    await run_in_threadpool(quota_precheck, db, who.owner, settings.quota_active_plans_per_owner)
    await run_in_threadpool(check_webhook, upload.webhook, settings)     # resolves the host: blocking
    source = upload.mesh.path or upload.mesh.read()
    triangles, obstacle_triangles = await checker.check(
        source, params_doc, upload.mesh_filename,
        tuple((spool.path or spool.read(), name) for spool, name in upload.obstacles), settings.max_plan_cost)
    now = utcnow()
    plan = PlanRow(id=str(uuid.uuid4()), owner=who.owner, status=PlanStatus.QUEUED, params=params_doc,
                   progress_stage=PlanStatus.QUEUED, progress_percent=0.0, created_at=now, attempts=0,
                   enqueued_at=now, idempotency_key=key, request_sha256=digest, webhook_url=upload.webhook,
                   webhook_state="pending" if upload.webhook else None, webhook_attempts=[] if upload.webhook else None)
    mesh = MeshRow(plan_id=plan.id, filename=upload.mesh_filename, size_bytes=upload.mesh.size, sha256=mesh_sha,
                   triangles=triangles)
    obstacles = [ObstacleRow(plan_id=plan.id, position=k, filename=name, size_bytes=spool.size, sha256=sha,
                             triangles=n)
                 for k, ((spool, name), sha, n) in enumerate(zip(upload.obstacles, obstacle_shas, obstacle_triangles))]
    return await run_in_threadpool(store_and_enqueue, db, queue, settings, plan, mesh, upload, who, obstacles)


def find_replay(db: Database, who: Caller, key: str, digest: str) -> dict | None:
    """The resource of the plan `key` made, if it made one with this request digest; 422 if with another."""
    # one Idempotency-Key namespace per owner (also for admin keys)
    with db.read() as conn:
        row = conn.execute(select(PlanRow.id, PlanRow.request_sha256)
                           .where(PlanRow.owner == who.owner, PlanRow.idempotency_key == key)).first()
        if row is None:
            return None
        if row.request_sha256 != digest:
            raise ApiError(422, "idempotency_key_reused",
                           "this Idempotency-Key was already used with a different mesh or params",
                           {"plan_id": row.id})
        return get_resource(conn, row.id, who)


def store_and_enqueue(db: Database, queue: PlanQueue, settings: Settings, plan: PlanRow, mesh: MeshRow,
                      upload: PlanUpload, who: Caller, obstacles: list[ObstacleRow] = ()) -> tuple[dict, bool]:
    """Store the plan, its mesh and its obstacle meshes in one transaction (within the owner's quota), then
    publish it; 503 (and nothing kept) when the broker is unreachable."""
    # committed before publishing, so a worker that takes the task at once finds the row
    try:
        with db.write() as s:
            quota = settings.quota_active_plans_per_owner
            if quota:
                if not db.is_sqlite:       # SQLite's writers take turns already (BEGIN IMMEDIATE)
                    s.execute(text("SELECT pg_advisory_xact_lock(hashtext(:owner))"), {"owner": who.owner})
                check_quota(s, who.owner, quota)
            s.add(plan)
            s.flush()
            mesh.content = upload.mesh.read()
            s.add(mesh)
            for row, (spool, _) in zip(obstacles, upload.obstacles):
                row.content = spool.read()
            s.add_all(obstacles)
    except IntegrityError:
        # the same Idempotency-Key raced in from another request
        replay = find_replay(db, who, plan.idempotency_key, plan.request_sha256) if plan.idempotency_key else None
        if replay:
            return replay, True
        raise
    try:
        queue.enqueue(plan.id)
    except Exception as exc:
        log.warning("broker unreachable, plan %s withdrawn: %s", plan.id, exc)
        with db.write() as s:
            s.execute(delete(PlanRow).where(PlanRow.id == plan.id))
        raise ApiError(503, "broker_unavailable", "the job queue is unreachable; nothing was queued, try again",
                       headers={"Retry-After": "5"}) from None
    return plan_resource(plan, mesh, None, []), False


# --- listing and deleting

def encode_cursor(created_at_iso: str, plan_id: str) -> str:
    raw = json.dumps([created_at_iso, plan_id]).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode_cursor(cursor: str) -> tuple[datetime, str]:
    try:
        created, plan_id = json.loads(base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)))
        return datetime.fromisoformat(created.replace("Z", "+00:00")), str(plan_id)
    except Exception:
        raise ApiError(422, "invalid_cursor", "the cursor is not one this service gave out",
                       [{"field": "cursor", "message": "unreadable cursor"}]) from None


def list_plans(db: Database, who: Caller, limit: int, cursor: str | None, status: PlanStatus | None) -> dict:
    """A page of the caller's plans, newest first, with the cursor and link of the next page."""
    where = [scope(who)]
    if status is not None:
        where.append(PlanRow.status == status)
    if cursor:
        created, last_id = decode_cursor(cursor)
        where.append(or_(PlanRow.created_at < created, and_(PlanRow.created_at == created, PlanRow.id < last_id)))
    query = RESOURCES.where(*where).order_by(PlanRow.created_at.desc(), PlanRow.id.desc()).limit(limit + 1)
    with db.read() as conn:
        items = load_resources(conn, query)
    next_cursor = next_link = None
    if len(items) > limit:
        items = items[:limit]
        next_cursor = encode_cursor(items[-1]["created_at"], items[-1]["id"])
        next_link = f"/plans?limit={limit}&cursor={next_cursor}" + (f"&status={status}" if status else "")
    return {"items": items, "next_cursor": next_cursor, "links": {"next": next_link}}


def delete_plan(db: Database, who: Caller, plan_id: str) -> None:
    """Cancel and delete: deleting the row is the cancel (a worker holding it sees the row gone within a
    second and kills its planning process, worker/planning.py; a queued message finds no row)."""
    with db.write() as s:
        gone = s.execute(delete(PlanRow).where(PlanRow.id == plan_id, scope(who))).rowcount
    if not gone:
        raise plan_not_found(plan_id)

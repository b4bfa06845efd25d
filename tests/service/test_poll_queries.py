"""What a poll of GET /plans/<id> costs the database (api.plans.resource_rendered), on both databases:
one statement for a finished plan whose resource is cached, and a fresh resource the moment the row
changes. In process (no HTTP): the statements are counted with SQLAlchemy's cursor events, which also
see driver SQL. The whole route, on a real stack, is tests/service/test_resource_cache.py's."""

from __future__ import annotations

import uuid
from contextlib import contextmanager

import pytest
from sqlalchemy import event, update

from api.auth import Caller
from api.errors import ApiError
from api.plans import resource_rendered
from api.resource_cache import ResourceCache
from storage import Database, MeshRow, PlanRow, PlanStatus, ResultRow, utcnow
from storage.migrate import upgrade

from .conftest import scratch_pg_database

pytestmark = pytest.mark.services      # PostgreSQL


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request, tmp_path):
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path}/poll.sqlite3"
        upgrade(url)
        database = Database(url)
        yield database
        database.dispose()
    else:
        with scratch_pg_database("poll_queries") as url:
            database = Database(url)
            yield database
            database.dispose()


def add_plan(db: Database, owner: str, status: str, webhook_url: str | None = None) -> str:
    plan_id = str(uuid.uuid4())
    with db.write() as session:
        session.add(PlanRow(id=plan_id, owner=owner, status=status, params={}, created_at=utcnow(),
                            finished_at=utcnow() if status == PlanStatus.SUCCEEDED else None,
                            request_sha256="0" * 64, webhook_url=webhook_url))
        session.flush()
        session.add(MeshRow(plan_id=plan_id, filename="m.stl", size_bytes=3, sha256="1" * 64, triangles=1,
                            content=b"abc"))
        if status == PlanStatus.SUCCEEDED:
            session.add(ResultRow(plan_id=plan_id, document={}, stats={"coverage": 0.5}, planner_seconds=1.0))
    return plan_id


@contextmanager
def statements(db: Database):
    seen: list[str] = []

    def count(conn, cursor, statement, *args):
        seen.append(statement)

    event.listen(db.engine, "before_cursor_execute", count)
    try:
        yield seen
    finally:
        event.remove(db.engine, "before_cursor_execute", count)


def test_a_cached_finished_plan_costs_one_statement(db):
    cache, alice = ResourceCache(16), Caller(owner="alice")
    plan_id = add_plan(db, "alice", PlanStatus.SUCCEEDED)
    first = resource_rendered(db, cache, plan_id, alice)
    with statements(db) as seen:
        again = resource_rendered(db, cache, plan_id, alice)
    assert again == first and len(seen) == 1, seen
    assert '"coverage":0.5' in first.body.decode() and first.etag.startswith('"')


def test_a_changed_row_is_read_again(db):
    cache, alice = ResourceCache(16), Caller(owner="alice")
    plan_id = add_plan(db, "alice", PlanStatus.SUCCEEDED, webhook_url="https://hooks.example.org/plans")
    before = resource_rendered(db, cache, plan_id, alice)
    with db.write() as session:      # a webhook delivery recorded by a worker
        session.execute(update(PlanRow).where(PlanRow.id == plan_id)
                        .values(webhook_state="delivered", webhook_attempts=[{"status": 204}]))
    after = resource_rendered(db, cache, plan_id, alice)
    assert after.etag != before.etag and '"delivered":true' in after.body.decode()
    with statements(db) as seen:
        assert resource_rendered(db, cache, plan_id, alice) == after
    assert len(seen) == 1, seen


def test_active_plans_are_never_cached_and_owners_stay_apart(db):
    cache, alice, bob = ResourceCache(16), Caller(owner="alice"), Caller(owner="bob")
    running = add_plan(db, "alice", PlanStatus.RUNNING)
    resource_rendered(db, cache, running, alice)
    assert running not in cache
    with db.write() as session:      # the worker's progress shows on the next poll
        session.execute(update(PlanRow).where(PlanRow.id == running).values(progress_percent=42.0))
    assert '"percent":42.0' in resource_rendered(db, cache, running, alice).body.decode()
    done = add_plan(db, "alice", PlanStatus.SUCCEEDED)
    resource_rendered(db, cache, done, alice)
    assert done in cache
    for plan_id in (running, done):      # cached or not, another owner's plan does not exist for bob
        with pytest.raises(ApiError) as caught:
            resource_rendered(db, cache, plan_id, bob)
        assert caught.value.code == "plan_not_found"
    assert resource_rendered(db, cache, done, Caller(owner="x", admin=True)).body

"""`spiral-inspect serve | worker | migrate`: run the planning service's parts (settings from the environment)."""

from __future__ import annotations

import os
import sys


def register(subparsers) -> None:
    serve = subparsers.add_parser("serve", help="run the REST API (uvicorn)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=1, help="uvicorn worker processes")
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(func=run_serve)

    worker = subparsers.add_parser("worker", help="run a Celery worker that plans queued plans")
    worker.add_argument("--concurrency", type=int, default=None,
                        help="plans run at once (default WORKER_CONCURRENCY, 1)")
    worker.add_argument("--hostname", default=None, help="Celery node name (default plans@<host>)")
    worker.add_argument("--log-level", default="info")
    worker.set_defaults(func=run_worker)

    migrate = subparsers.add_parser("migrate", help="apply the database migrations (alembic upgrade head)")
    migrate.add_argument("--revision", default="head")
    migrate.set_defaults(func=run_migrate)


def _check_schema() -> int:
    """0 if the database schema is current; else print why (and what to run) and return 2."""
    from storage import Database, SchemaNotCurrent, get_settings

    db = Database(get_settings().database_url)
    try:
        db.check_schema()
    except SchemaNotCurrent as exc:
        print(f"spiral-inspect: refusing to start: {exc}", file=sys.stderr)
        return 2
    finally:
        db.dispose()
    return 0


def run_serve(args) -> int:
    if rc := _check_schema():
        return rc
    import uvicorn

    uvicorn.run("api.app:create_app", factory=True, host=args.host, port=args.port, workers=args.workers,
                log_level=args.log_level)
    return 0


def run_worker(args) -> int:
    if rc := _check_schema():
        return rc
    from worker.app import app

    argv = ["worker", f"--loglevel={args.log_level}", "--without-gossip", "--without-mingle",
            "-Q", app.conf.task_default_queue]
    if args.concurrency:
        argv.append(f"--concurrency={args.concurrency}")
    argv.append(f"--hostname={args.hostname or f'plans-{os.getpid()}@%h'}")
    app.worker_main(argv)
    return 0


def run_migrate(args) -> int:
    from storage import Database, get_settings
    from storage.db import safe_url
    from storage.migrate import upgrade

    url = get_settings().database_url
    upgrade(url, args.revision)
    db = Database(url)
    print(f"spiral-inspect: database {safe_url(url)} is at schema revision {db.schema_revision()}")
    db.dispose()
    return 0


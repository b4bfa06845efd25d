"""`spiral-inspect serve | worker | migrate`: run the planning service's parts (settings from the environment)."""

from __future__ import annotations

import os
import sys


def register(subparsers) -> None:
    serve = subparsers.add_parser("serve", help="run the REST API (uvicorn)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=None,
                       help="uvicorn worker processes (default API_WORKERS, 2)")
    serve.add_argument("--log-level", default="info")
    serve.set_defaults(func=run_serve)

    worker = subparsers.add_parser("worker", help="run a Celery worker that plans queued plans")
    worker.add_argument("--concurrency", type=int, default=None,
                        help="plans run at once (default WORKER_CONCURRENCY, 1)")
    worker.add_argument("--hostname", default=None, help="Celery node name (default plans@<host>)")
    worker.add_argument("--log-level", default="info")
    worker.set_defaults(func=run_worker)

    keys = subparsers.add_parser("keys", help="API keys: create, list, revoke (stored as SHA-256 digests)")
    keys_sub = keys.add_subparsers(dest="keys_command", required=True)
    create = keys_sub.add_parser("create", help="make a key and print it (once: only its digest is kept)")
    create.add_argument("--owner", required=True, help="whose plans the key sees and makes")
    create.add_argument("--admin", action="store_true", help="an operations key: sees and deletes every plan")
    keys_sub.add_parser("list", help="the keys (id, owner, admin, created, revoked); never the keys themselves")
    revoke = keys_sub.add_parser("revoke", help="revoke a key by its id")
    revoke.add_argument("key_id")
    keys.set_defaults(func=run_keys)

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


def _keys_guard(host: str) -> int:
    """Off loopback, keys are required: refuse to start without any (or with API_AUTH=off)."""
    from storage import get_settings
    from storage.keys import bind_refusal, is_loopback

    if is_loopback(host):
        return 0
    if refusal := bind_refusal(host, get_settings()):
        print(f"spiral-inspect: refusing to start: {refusal}", file=sys.stderr)
        return 2
    os.environ["API_AUTH"] = "required"      # for this process and uvicorn's workers: never fall back to no keys
    get_settings.cache_clear()
    return 0


def run_serve(args) -> int:
    if rc := _check_schema():
        return rc
    if rc := _keys_guard(args.host):
        return rc
    import uvicorn

    from storage import get_settings

    settings = get_settings()
    uvicorn.run("api.app:create_app", factory=True, host=args.host, port=args.port,
                workers=args.workers or settings.api_workers, loop=settings.api_loop, log_level=args.log_level)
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



def run_keys(args) -> int:
    from storage import Database, get_settings
    from storage.keys import create_key, list_keys, revoke_key

    if rc := _check_schema():
        return rc
    db = Database(get_settings().database_url)
    try:
        if args.keys_command == "create":
            key_id, key = create_key(db, args.owner, admin=args.admin)
            print(f"key id {key_id} for owner {args.owner!r}{' (admin)' if args.admin else ''}; the key, shown "
                  "only now:", file=sys.stderr)
            print(key)
        elif args.keys_command == "list":
            for k in list_keys(db):
                state = f"revoked {k['revoked_at']:%Y-%m-%d %H:%M}" if k["revoked_at"] else "active"
                print(f"{k['id']}  {k['owner']:<24} {'admin' if k['admin'] else 'user '}  "
                      f"created {k['created_at']:%Y-%m-%d %H:%M}  {state}")
        elif args.keys_command == "revoke":
            if not revoke_key(db, args.key_id):
                print(f"spiral-inspect: no active key {args.key_id}", file=sys.stderr)
                return 1
            print(f"revoked {args.key_id} (the API forgets it within KEY_CACHE_S)", file=sys.stderr)
    finally:
        db.dispose()
    return 0

"""Which plans have a message waiting in the broker: so the sweeper republishes only plans whose
message is really gone (a Redis restarted without its data), not every plan that waits in a long queue.

Reads the broker's own storage through kombu: for Redis, the queue lists (one per priority step) and
the hash of delivered but unacknowledged messages; for the filesystem broker, the message files of the
queue folder. Returns None when it cannot tell (another broker, an error): the sweeper then
republishes by age alone, and the task ignores the extra message.
"""

from __future__ import annotations

import json
import logging
import os

from .settings import PLAN_TASK

log = logging.getLogger("spiral_inspect.sweep")


def publish_plan(celery_app, plan_id: str) -> None:
    """Publish the plan task (task id = plan id, which pending_plan_ids reads back). Raises when the
    broker is unreachable. The API's queue and the worker's sweeper both publish through this."""
    celery_app.send_task(PLAN_TASK, args=[plan_id], task_id=plan_id, retry=True)


def _task_id(raw) -> str | None:
    try:
        message = json.loads(raw)
        if isinstance(message, list):          # unacked entries: [message, exchange, routing_key]
            message = message[0]
        return message["headers"]["id"]
    except (ValueError, KeyError, TypeError, IndexError):
        return None


def broker_transport(celery_app) -> str:
    """The kind of transport kombu makes of the app's broker URL: "redis" for redis://, rediss://,
    redis+socket:// and sentinel:// alike, "filesystem", ... (nothing connects)."""
    with celery_app.connection_for_write() as conn:
        return conn.transport.driver_type


def pending_plan_ids(celery_app, queue: str) -> set[str] | None:
    try:
        options = celery_app.conf.broker_transport_options or {}
        with celery_app.connection_for_write() as conn:
            return _pending(conn, options, queue)
    except Exception as exc:
        log.warning("could not list the broker's waiting messages (%s: %s): republishing by age",
                    exc.__class__.__name__, str(exc)[:200])
    return None


def _pending(conn, options: dict, queue: str) -> set[str] | None:
    """The plan ids waiting in the broker behind connection `conn`; None for a broker it cannot read."""
    transport = conn.transport.driver_type
    if transport == "filesystem":
        folder = options.get("data_folder_in")
        ids = set()
        for entry in os.scandir(folder):
            if entry.name.endswith(f".{queue}.msg"):
                try:
                    with open(entry.path, "rb") as fh:
                        ids.add(_task_id(fh.read()))
                except OSError:       # taken by a worker meanwhile
                    continue
        return ids - {None}
    if transport == "redis":
        channel = conn.default_channel
        client = channel.client
        ids = set()
        for key in {channel._q_for_pri(queue, pri) for pri in channel.priority_steps}:
            ids.update(_task_id(raw) for raw in client.lrange(key, 0, -1))
        ids.update(_task_id(raw) for raw in client.hvals(channel.unacked_key))
        return ids - {None}
    return None

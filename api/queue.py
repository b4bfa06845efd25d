"""Enqueueing plans by task name: the API has a Celery app for sending only (it never imports worker/)."""

from __future__ import annotations

from celery import Celery

from storage import Settings
from storage.pending import publish_plan


class PlanQueue:
    def __init__(self, settings: Settings):
        self.celery = Celery("spiral_inspect_api")
        self.celery.conf.update(settings.celery_config())

    def enqueue(self, plan_id: str) -> None:
        """Publish the plan task (task id = plan id). Raises when the broker is unreachable."""
        publish_plan(self.celery, plan_id)

    def ping(self, timeout: float = 2.0) -> None:
        """Raise unless the broker accepts a connection."""
        # for Redis, opening the channel PINGs the server, so a loading or refusing server counts as down
        with self.celery.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=timeout)
            conn.default_channel

    def close(self) -> None:
        self.celery.close()

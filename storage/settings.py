"""Service settings, read from the environment: the one class the API, the worker and the CLI share.

The embedded default needs no server: SQLite for data and kombu's filesystem transport as the
Celery broker, both under ./var. Point DATABASE_URL and BROKER_URL at PostgreSQL and Redis for the
distributed deployment.
"""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from planner_core.budget import DEFAULT_MAX_PLAN_COST

# the Celery task the API enqueues by name (api/ never imports worker/)
PLAN_TASK = "spiral_inspect.plan"
FILESYSTEM_BROKER = "filesystem://"


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="", case_sensitive=False, extra="ignore")

    database_url: str = Field("sqlite:///var/spiral-inspect.sqlite3",
                              description="SQLAlchemy URL: sqlite:///path or postgresql://user@host/db (psycopg 3).")
    broker_url: str = Field(FILESYSTEM_BROKER + "var/broker",
                            description="Celery broker: redis://host:6379/0, or filesystem://<folder> (no server).")
    broker_master_name: str = Field("", description="With a Redis Sentinel broker (BROKER_URL=sentinel://host:26379, "
                                    "several joined by ;): the name of the master the Sentinels watch.")
    plan_queue: str = Field("plans", description="Celery queue the plan tasks go to.")
    max_upload_bytes: int = Field(64 * 1024 * 1024, gt=0, description="Largest mesh upload accepted, bytes.")
    max_triangles: int = Field(1_000_000, gt=0, description="Largest mesh accepted, triangles (caps params.max_triangles).")
    plan_soft_time_limit_s: float = Field(600.0, gt=0, description="Planning time after which a plan fails with time_limit_exceeded.")
    plan_hard_time_limit_s: float = Field(660.0, gt=0, description="Planning time after which the worker process is killed.")
    plan_memory_limit_mb: int = Field(8192, ge=0, description="Address space a worker's pool process may use, MB "
                                      "(RLIMIT_AS); past it a plan fails with memory_limit_exceeded. 0: no limit.")
    plan_max_attempts: int = Field(3, ge=1, description="Deliveries of one plan (worker crashes) before it is failed.")
    plan_lease_s: float = Field(30.0, gt=0, description="A running plan's lease: a worker renews it every third of this; "
                                "a plan whose lease ran out (its worker died) is requeued by the sweeper.")
    sweep_interval_s: float = Field(10.0, gt=0, description="How often the API and each worker look for expired leases and "
                                    "lost messages.")
    plan_requeue_after_s: float = Field(300.0, gt=0, description="A plan queued this long since its last publish is "
                                        "published again when the broker cannot say whether it holds its message.")
    max_plan_cost: float = Field(DEFAULT_MAX_PLAN_COST, gt=0, description="Most work a plan may take, as the planner estimates it at "
                                 "upload from the mesh and parameters (ray equivalents: occupancy cells, viewpoint "
                                 "candidates and visibility rays weighed together); over it POST /plans answers 422.")
    plan_message_grace_s: float = Field(15.0, gt=0, description="A plan queued this long since its last publish whose "
                                        "message is in no broker queue nor among the unacknowledged ones (the broker "
                                        "lost it, e.g. a restart without its data) is published again.")
    webhook_secret: str = Field("", description="The deployment's secret for signing webhook deliveries (HMAC-SHA256 of the "
                                "body, in X-Spiral-Signature); empty: POST /plans takes no webhook.")
    webhook_allowed_networks: str = Field("", description="Comma-separated CIDRs a webhook host may resolve to although "
                                          "they are not public (loopback, private, link-local); empty: public only.")
    webhook_max_attempts: int = Field(5, ge=1, description="Deliveries tried per webhook before it is given up.")
    webhook_retry_s: float = Field(5.0, gt=0, description="Wait before the second delivery attempt; doubled after each.")
    webhook_timeout_s: float = Field(5.0, gt=0, description="How long one delivery waits for the receiver's answer.")
    progress_interval_s: float = Field(0.5, ge=0, description="Least time between two progress writes of a plan.")
    worker_concurrency: int = Field(1, ge=1, description="Plans one worker process runs at once.")
    api_keys: str = Field("", description="Comma-separated key=owner pairs, hashed at start and never stored (keys made "
                          "with `spiral-inspect keys create` live hashed in the database).")
    api_auth: Literal["auto", "required", "off"] = Field(
        "auto", description="auto: a key is needed once any key exists; required: always (set by `serve` on a "
                            "non-loopback address); off: never (refused on a non-loopback address).")
    key_cache_s: float = Field(10.0, ge=0, description="How long the API caches a key lookup (a revoked key works "
                                                       "up to this long).")
    rate_limit_per_s: float = Field(50.0, ge=0, description="Requests per second per key (per client address without "
                                                             "keys) to /plans*, in each API process; 0: no limit.")
    rate_limit_burst: int = Field(200, ge=1, description="Requests a key may send at once before the rate applies.")
    api_workers: int = Field(2, ge=1, description="API (uvicorn) processes `spiral-inspect serve` runs; each has its "
                             "own rate limiter, key cache and resource cache.")
    api_loop: Literal["asyncio", "uvloop"] = Field(
        "asyncio", description="The API processes' event loop. asyncio's serves many keep-alive clients in turn; "
        "uvloop's answers more requests per second but lets some clients wait far longer (bench/results/get.md).")
    resource_cache_size: int = Field(1000, ge=0, description="Finished plans' resources each API process keeps "
                                     "rendered (checked against the plan's row on every GET); 0: no cache.")
    cors_origins: str = Field("", description="Comma-separated origins allowed by CORS; empty (default): CORS off.")
    auth_failures_per_s: float = Field(1.0, ge=0, description="Failed authentications per second per client address "
                                       "(on average) before 429 rate_limited, in each API process; 0: no limit.")
    auth_failures_burst: int = Field(20, ge=1, description="Failed authentications a client address may make at "
                                     "once before auth_failures_per_s applies.")
    quota_active_plans_per_owner: int = Field(100, ge=0, description="Plans one owner may have queued or running at "
                                              "once; past it POST /plans answers 429 quota_exceeded. 0: no quota.")
    mesh_check_processes: int = Field(2, ge=1, description="Child processes the API checks uploaded meshes in "
                                      "(at once); each check gets a fresh one.")

    @field_validator("webhook_allowed_networks")
    @classmethod
    def _networks(cls, text: str) -> str:
        from .webhooks import parse_networks

        parse_networks(text)      # a mistyped network stops the service at start, not at the first webhook
        return text

    @field_validator("database_url")
    @classmethod
    def _psycopg3(cls, url: str) -> str:
        # the psycopg2 driver SQLAlchemy picks for plain postgresql:// is not installed
        for prefix in ("postgres://", "postgresql://"):
            if url.startswith(prefix):
                return "postgresql+psycopg://" + url[len(prefix):]
        return url

    @property
    def broker_folder(self) -> str | None:
        """The folder of the filesystem broker, None for a server broker."""
        if not self.broker_url.startswith(FILESYSTEM_BROKER):
            return None
        return os.path.abspath(self.broker_url[len(FILESYSTEM_BROKER):] or "var/broker")

    def api_key_owners(self) -> dict[str, str]:
        pairs = [p.strip() for p in self.api_keys.split(",") if p.strip()]
        return dict(p.split("=", 1) if "=" in p else (p, p) for p in pairs)

    def celery_config(self) -> dict:
        """Celery configuration both the API (to send) and the worker (to consume) use."""
        config = {
            "broker_url": self.broker_url,
            "broker_connection_retry_on_startup": True,
            "broker_connection_timeout": 2,
            "task_default_queue": self.plan_queue,
            "task_routes": {PLAN_TASK: {"queue": self.plan_queue}},
            "task_ignore_result": True,      # the database holds job state, not a result backend
            "task_serializer": "json",
            "accept_content": ["json"],
            # a publish to a dead broker fails fast so POST can answer 503
            "task_publish_retry_policy": {"max_retries": 2, "interval_start": 0, "interval_step": 0.2, "interval_max": 0.5},
        }
        folder = self.broker_folder
        if folder:
            queue_dir = os.path.join(folder, "queue")
            done_dir = os.path.join(folder, "processed")
            for d in (queue_dir, done_dir):
                os.makedirs(d, exist_ok=True)
            config["broker_url"] = FILESYSTEM_BROKER
            config["broker_transport_options"] = {
                "data_folder_in": queue_dir, "data_folder_out": queue_dir,
                # a processed folder on the same filesystem makes taking a message an atomic rename,
                # so two workers never get the same one
                "store_processed": True, "processed_folder": done_dir,
                "control_folder": os.path.join(folder, "control"),
                "polling_interval": 0.05,
            }
        else:
            config["broker_transport_options"] = {"visibility_timeout": int(self.plan_hard_time_limit_s) + 600}
            if self.broker_master_name:
                config["broker_transport_options"]["master_name"] = self.broker_master_name
        return config


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()

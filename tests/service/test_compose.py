"""No Docker engine runs here: check docker-compose.yml against the code instead of running it.

Its services, their commands (parsed by the real CLI) and environment must match the settings the
code reads, and the URLs must point at the compose services with their credentials.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import urlsplit

import yaml

from spiral_inspect.cli import build_parser
from storage import Settings

REPO = Path(__file__).resolve().parents[2]
APP_SERVICES = {"migrate": "migrate", "api": "serve", "worker": "worker"}


def compose() -> dict:
    doc = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    return doc["services"]


def environment(service: dict) -> dict[str, str]:
    env = service.get("environment", {})
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    # ${NAME:-default} interpolation as compose does it with NAME unset
    return {k: re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", str(v)) for k, v in env.items()}


def test_services_and_commands():
    services = compose()
    assert set(services) == {"postgres", "redis", *APP_SERVICES}
    parser = build_parser()
    for name, subcommand in APP_SERVICES.items():
        service = services[name]
        assert service["build"] == "." and (REPO / "Dockerfile").is_file()
        command = service["command"]
        assert command[0] == "spiral-inspect"
        args = parser.parse_args(command[1:])      # exits (fails the test) on a flag the CLI lacks
        assert args.command == subcommand
    api_args = parser.parse_args(services["api"]["command"][1:])
    assert api_args.host == "0.0.0.0"
    assert services["api"]["ports"] == [f"{api_args.port}:{api_args.port}"]
    # workers scale (`--scale worker=4`): nothing that pins one instance
    assert not {"ports", "container_name"} & set(services["worker"])
    for name in ("api", "worker"):
        assert services[name]["depends_on"]["migrate"]["condition"] == "service_completed_successfully"


def test_environment_matches_the_settings():
    services = compose()
    fields = {name.upper() for name in Settings.model_fields}
    pg_env = services["postgres"]["environment"]
    for name in APP_SERVICES:
        env = environment(services[name])
        assert set(env) <= fields, f"{name} sets variables the code never reads: {set(env) - fields}"
        assert {"DATABASE_URL", "BROKER_URL"} <= set(env)
        settings = Settings(**{k.lower(): v for k, v in env.items()})
        db = urlsplit(settings.database_url)
        assert db.scheme == "postgresql+psycopg" and db.hostname == "postgres" and (db.port or 5432) == 5432
        assert (db.username, db.password, db.path.lstrip("/")) == (
            pg_env["POSTGRES_USER"], pg_env["POSTGRES_PASSWORD"], pg_env["POSTGRES_DB"])
        broker = urlsplit(settings.broker_url)
        assert broker.scheme == "redis" and broker.hostname == "redis" and (broker.port or 6379) == 6379
        assert settings.broker_folder is None
        assert settings.plan_hard_time_limit_s > settings.plan_soft_time_limit_s
    # every app service sees the same settings
    assert len({tuple(sorted(environment(services[n]).items())) for n in APP_SERVICES}) == 1

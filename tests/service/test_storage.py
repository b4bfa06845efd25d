"""Storage pieces without a running service: URL handling, transient-error classification."""

from __future__ import annotations

import pytest
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from storage import Database, Settings, is_transient
from spiral_inspect.service_stack import free_port


def test_postgres_urls_use_psycopg3():
    for url in ("postgresql://u@h/db", "postgres://u@h/db", "postgresql+psycopg://u@h/db"):
        assert Settings(database_url=url).database_url == "postgresql+psycopg://u@h/db"


def test_filesystem_broker_folder(tmp_path):
    settings = Settings(broker_url=f"filesystem://{tmp_path}/b")
    assert settings.broker_folder == f"{tmp_path}/b"
    options = settings.celery_config()["broker_transport_options"]
    assert options["data_folder_in"] == options["data_folder_out"] == f"{tmp_path}/b/queue"
    assert Settings(broker_url="redis://h:6379/0").broker_folder is None


def error_of(database_url: str, sql: str = "SELECT 1") -> SQLAlchemyError:
    db = Database(database_url)
    try:
        with db.engine.connect() as conn:
            conn.execute(text(sql))
    except SQLAlchemyError as exc:
        return exc
    finally:
        db.dispose()
    raise AssertionError("no error")


def test_transient_errors_are_told_apart(pg_database):
    # nothing listens there: a retry may cure it
    assert is_transient(error_of(f"postgresql+psycopg://postgres@127.0.0.1:{free_port()}/x"))
    # a wrong statement will fail every time
    url = Settings(database_url=pg_database).database_url
    assert not is_transient(error_of(url, "SELECT * FROM no_such_table"))
    assert not is_transient(error_of(url, "SELEC 1"))

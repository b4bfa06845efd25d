"""Engines, sessions and the schema-version check, for PostgreSQL (psycopg 3) and SQLite."""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

from sqlalchemy import Connection, Engine, create_engine, event, text
from sqlalchemy.engine import make_url
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError, ProgrammingError
from sqlalchemy.orm import Session, sessionmaker

from .models import SCHEMA_REVISION


class SchemaNotCurrent(RuntimeError):
    """The database schema is not the revision this code needs: run the migrations."""


def make_engine(database_url: str) -> Engine:
    url = make_url(database_url)
    if url.get_backend_name() == "sqlite":
        if url.database and url.database != ":memory:":
            os.makedirs(os.path.dirname(os.path.abspath(url.database)), exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})
        _configure_sqlite(engine)
        return engine
    # pre_ping: a restarted PostgreSQL must not cost the next request an error
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20,
                         connect_args={"connect_timeout": 3})


def _configure_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):
        # the driver's own transaction handling is off so BEGIN below is ours
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        # WAL: readers don't block the one writer; the API and workers are separate processes
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA busy_timeout=30000")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):
        # writers take the write lock up front: a deferred transaction that upgrades later can fail
        # at once with SQLITE_BUSY instead of waiting for busy_timeout
        if conn.get_execution_options().get("sqlite_autocommit"):
            return      # a read: each statement on its own, as on PostgreSQL (no BEGIN/ROLLBACK per read)
        mode = "IMMEDIATE" if conn.get_execution_options().get("sqlite_write") else "DEFERRED"
        conn.exec_driver_sql(f"BEGIN {mode}")


class Database:
    """An engine and its sessions. `write()` for transactions that change rows, `read()` for the rest."""

    def __init__(self, database_url: str):
        self.url = database_url
        self.engine = make_engine(database_url)
        self.is_sqlite = self.engine.dialect.name == "sqlite"
        self._write = sessionmaker(self.engine.execution_options(sqlite_write=True), expire_on_commit=False)
        # reads run each statement on its own (no BEGIN/ROLLBACK round trips), on both databases
        self._reader = self.engine.execution_options(
            **({"sqlite_autocommit": True} if self.is_sqlite else {"isolation_level": "AUTOCOMMIT"}))

    @contextmanager
    def write(self) -> Iterator[Session]:
        with self._write.begin() as session:
            yield session

    @contextmanager
    def read(self) -> Iterator[Connection]:
        """A plain connection for reads (the ORM session's bookkeeping costs more than the query)."""
        with self._reader.connect() as conn:
            yield conn

    def ping(self) -> None:
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def schema_revision(self) -> str | None:
        with self.engine.connect() as conn:
            try:
                return conn.execute(text("SELECT version_num FROM alembic_version")).scalar()
            except (OperationalError, ProgrammingError) as exc:
                if is_transient(exc):
                    raise
                return None   # no alembic_version table: never migrated

    def check_schema(self) -> None:
        """Raise SchemaNotCurrent unless the database is at SCHEMA_REVISION."""
        found = self.schema_revision()
        if found == SCHEMA_REVISION:
            return
        where = safe_url(self.url)
        if found is None:
            raise SchemaNotCurrent(
                f"the database {where} has no schema (it was never migrated); this code needs revision "
                f"{SCHEMA_REVISION}: run `spiral-inspect migrate` (alembic upgrade head) first")
        raise SchemaNotCurrent(
            f"the database {where} is at schema revision {found}, this code needs {SCHEMA_REVISION}: the schema "
            f"is behind (or from another version of the code); run `spiral-inspect migrate` (alembic upgrade head)")

    def dispose(self) -> None:
        self.engine.dispose()


def safe_url(url: str) -> str:
    return make_url(url).render_as_string(hide_password=True)


# SQLSTATE classes that mean "try again": connection (08), resources (53), operator intervention
# (57, e.g. a restarting server), serialization failure / deadlock (40001, 40P01)
_TRANSIENT_SQLSTATE = ("08", "53", "57", "40001", "40P01")


def is_transient(exc: BaseException) -> bool:
    """True for database errors a retry may cure (lost connection, server restarting, locked, deadlock)."""
    if isinstance(exc, DBAPIError) and exc.connection_invalidated:
        return True
    if isinstance(exc, InterfaceError):
        return True
    orig = getattr(exc, "orig", None)
    state = getattr(orig, "sqlstate", None) or getattr(orig, "pgcode", None)
    if state:
        return any(state.startswith(p) for p in _TRANSIENT_SQLSTATE)
    if isinstance(exc, OperationalError):
        msg = str(orig or exc).lower()
        # SQLite: locked or busy; psycopg without a state: the server went away
        return any(m in msg for m in ("locked", "busy", "connection", "server closed", "timeout"))
    return False

"""Apply the Alembic migrations (`spiral-inspect migrate`, tests, `make run`)."""

from __future__ import annotations

import os
from pathlib import Path

from alembic import command
from alembic.config import Config

# alembic.ini sits at the top of the checkout (deployments install it editable or copy the tree)
ALEMBIC_INI = Path(os.environ.get("ALEMBIC_CONFIG", Path(__file__).resolve().parents[1] / "alembic.ini"))


def alembic_config(database_url: str | None = None) -> Config:
    if not ALEMBIC_INI.is_file():
        raise FileNotFoundError(f"alembic.ini not found at {ALEMBIC_INI}: set ALEMBIC_CONFIG")
    config = Config(str(ALEMBIC_INI))
    config.attributes["configure_logger"] = False
    if database_url:
        config.set_main_option("sqlalchemy.url", database_url.replace("%", "%%"))
    return config


def upgrade(database_url: str | None = None, revision: str = "head") -> None:
    command.upgrade(alembic_config(database_url), revision)


def downgrade(database_url: str | None = None, revision: str = "base") -> None:
    command.downgrade(alembic_config(database_url), revision)


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config()).get_current_head()

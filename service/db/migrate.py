"""Apply Alembic migrations programmatically (at service start and via `winnow migrate`)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, text

import migrations


def alembic_config() -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(Path(migrations.__file__).parent))
    return cfg


# Any constant: every Winnow process that migrates takes this one lock.
_MIGRATION_LOCK = 0x5717_0A11


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Safe when many replicas start at once: migrations run one process at a time (an advisory
    lock on PostgreSQL, the write lock on SQLite), and the later ones find the schema at head."""
    cfg = alembic_config()
    with engine.begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _MIGRATION_LOCK})
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def downgrade(engine: Engine, revision: str) -> None:
    cfg = alembic_config()
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, revision)


def current(engine: Engine) -> str | None:
    with engine.connect() as conn:
        rev: str | None = MigrationContext.configure(conn).get_current_revision()
        return rev


def head() -> str | None:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()

"""Alembic environment. The service passes its own connection (see service/db/migrate.py);
the `alembic` command line uses `sqlalchemy.url` from alembic.ini or WINNOW_DATABASE_URL."""

from __future__ import annotations

import os

from alembic import context

from service.db.engine import make_engine
from service.db.models import Base

config = context.config
target_metadata = Base.metadata


def _url() -> str:
    url = os.environ.get("WINNOW_DATABASE_URL") or config.get_main_option("sqlalchemy.url")
    if not url:
        from service.config import Settings

        url = Settings.from_env().resolved_database_url
    return url


def _run(connection: object) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=True,  # SQLite can only ALTER by copying the table
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


if context.is_offline_mode():
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()
elif (conn := config.attributes.get("connection")) is not None:
    _run(conn)
else:
    engine = make_engine(_url())
    with engine.connect() as connection:
        _run(connection)
    engine.dispose()

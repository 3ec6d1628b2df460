"""Bulk reads that skip SQLAlchemy's per-row processing.

Dataset statistics read 10^5 rows; building a Row object for each costs more than the query.
These run a Core statement on the DB-API cursor directly and return plain tuples. Only use them
for columns whose Python value needs no type processing (numbers, strings, bytes).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from sqlalchemy import Select
from sqlalchemy.orm import Session


def _cursor(session: Session, stmt: Select[*tuple[Any, ...]]) -> Any:
    conn = session.connection()
    # render_postcompile expands IN (...) lists into plain parameters.
    compiled = stmt.compile(dialect=conn.dialect, compile_kwargs={"render_postcompile": True})
    params: Any = compiled.params
    if compiled.positional:
        params = tuple(compiled.params[name] for name in compiled.positiontup or ())
    cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    cursor.execute(str(compiled), params)
    return cursor


def iter_tuples(
    session: Session, stmt: Select[*tuple[Any, ...]], batch: int
) -> Iterator[list[tuple[Any, ...]]]:
    """The rows in lists of at most `batch`, so a large read never holds them all at once."""
    cursor = _cursor(session, stmt)
    try:
        while rows := cursor.fetchmany(batch):
            yield list(rows)
    finally:
        cursor.close()


def fetch_tuples(session: Session, stmt: Select[*tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    cursor = _cursor(session, stmt)
    try:
        return list(cursor.fetchall())
    finally:
        cursor.close()

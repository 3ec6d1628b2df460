"""Bulk reads that skip SQLAlchemy's per-row processing.

Dataset statistics read 10^5 rows; building a Row object for each costs more than the query.
These run a Core statement on the DB-API cursor directly and return plain tuples. Only use them
for columns whose Python value needs no type processing (numbers, strings, bytes).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select
from sqlalchemy.orm import Session


def fetch_tuples(session: Session, stmt: Select[*tuple[Any, ...]]) -> list[tuple[Any, ...]]:
    conn = session.connection()
    # render_postcompile expands IN (...) lists into plain parameters.
    compiled = stmt.compile(dialect=conn.dialect, compile_kwargs={"render_postcompile": True})
    params: Any = compiled.params
    if compiled.positional:
        params = tuple(compiled.params[name] for name in compiled.positiontup or ())
    cursor = conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]
    try:
        cursor.execute(str(compiled), params)
        return list(cursor.fetchall())
    finally:
        cursor.close()

"""A column IN a list of ids of any length, as one bound parameter.

`column.in_(ids)` binds one parameter per id, and servers cap a statement's parameters
(PostgreSQL's protocol at 65,535, SQLite at 32,766): a list of 10^5 ids is an error, not a slow
query. Past `MANY` ids the list goes as one JSON text, unpacked by the database (SQLite's
`json_each`, PostgreSQL's `json_array_elements_text`) into a subquery.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from sqlalchemy import Boolean, ColumnElement, literal
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import QueryableAttribute

Column = ColumnElement[Any] | QueryableAttribute[Any]
MANY = 1_000  # below this, the plain IN list (its plans and statement cache are the usual)


class _InJson(ColumnElement[bool]):
    inherit_cache = False  # the list is in the statement: nothing to cache
    type = Boolean()

    def __init__(self, column: Column, ids: Sequence[str]) -> None:
        self.column = column
        self.ids = literal(json.dumps(list(ids)))


@compiles(_InJson)
def _sqlite(element: _InJson, compiler: Any, **kw: Any) -> str:
    column, ids = compiler.process(element.column, **kw), compiler.process(element.ids, **kw)
    return f"{column} IN (SELECT value FROM json_each({ids}))"


@compiles(_InJson, "postgresql")
def _postgresql(element: _InJson, compiler: Any, **kw: Any) -> str:
    column, ids = compiler.process(element.column, **kw), compiler.process(element.ids, **kw)
    return f"{column} IN (SELECT json_array_elements_text(CAST({ids} AS json)))"


def in_ids(column: Column, ids: Sequence[str]) -> ColumnElement[bool]:
    """`column IN ids`, however many ids there are."""
    if len(ids) < MANY:
        return column.in_(list(ids))
    return _InJson(column, ids)

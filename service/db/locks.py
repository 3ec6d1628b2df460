"""Turns between the writers that name a blob and the removers of one.

A row that names a blob commits after the blob is published (so a committed row always has
its blob), and a remover — an episode's deletion, the orphan sweep — deletes a blob only after
checking that no row names it. Without turns a remover can check before a writer commits and
delete after the writer published, leaving the writer's new row without its blob. So a remover
checks and deletes inside a transaction that holds `blob(..., exclusive=True)`, and a writer,
inside its transaction before it commits, holds it shared and makes sure the blob is there
(publishing its staged copy again if not): whichever comes second sees what the first did.

PostgreSQL: a transaction-scoped advisory lock keyed by the hash. SQLite: a write transaction
holds the database's write lock from its BEGIN IMMEDIATE (service/db/sqlite.py), which already
makes the two take turns.
"""

from __future__ import annotations

from functools import cache

from sqlalchemy import TextClause, text
from sqlalchemy.orm import Session


def blob(session: Session, sha256: str, *, exclusive: bool) -> None:
    """Hold the blob's lock until the session's transaction ends."""
    if session.get_bind().dialect.name == "postgresql":
        session.connection().execute(_lock(exclusive), {"b_sha": sha256})


@cache
def _lock(exclusive: bool) -> TextClause:
    fn = "pg_advisory_xact_lock" if exclusive else "pg_advisory_xact_lock_shared"
    return text(f"SELECT {fn}(hashtextextended(:b_sha, 0))")

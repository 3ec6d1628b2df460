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


def signature_bands(session: Session, bands: list[tuple[int, int]]) -> None:
    """Hold the locks of these (band index, value) pairs of near-duplicate signatures until
    the transaction ends (service/episodes/neardup.py): two twins share a band, so the second
    to store its signature waits for the first to commit and then finds it. Taken in sorted
    order, so two batches that share bands cannot wait for each other in a circle; on
    SQLite writers already take turns."""
    if bands and session.get_bind().dialect.name == "postgresql":
        keys = sorted({f"signature band {k} {value}" for k, value in bands})
        session.connection().execute(_band_locks(), {"b_keys": keys})


@cache
def _band_locks() -> TextClause:
    # One statement for all of them, in one order every transaction shares (the keys' hashes,
    # sorted in the inner query, are locked one after another as the outer one reads them).
    return text(
        "SELECT pg_advisory_xact_lock(h) FROM (SELECT hashtextextended(k, 0) AS h "
        "FROM unnest(CAST(:b_keys AS text[])) AS k ORDER BY h) AS sorted_keys"
    )


@cache
def _lock(exclusive: bool) -> TextClause:
    fn = "pg_advisory_xact_lock" if exclusive else "pg_advisory_xact_lock_shared"
    return text(f"SELECT {fn}(hashtextextended(:b_sha, 0))")

"""The eligibility generation: one counter every writer that can change a mix's input bumps.

Uploads, claims, finished or failed jobs, reviews, flags and policy or mapping changes bump it
in their own transaction, and stamp the episodes they touched with the new value
(`episodes.change_seq`). Readers compare it with the generation their index was built at and
re-read only the episodes stamped above it.

Why that is safe: the bump is an UPDATE of one row, so it holds that row's lock until commit.
Writers therefore commit in generation order, and a reader that sees generation G also sees
every episode stamped at or below G. The lock is held from the bump to the commit, so a
writer bumps last, after its other statements: concurrent writers (PostgreSQL) then queue on
the counter only for the commit itself.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from functools import cache

from sqlalchemy import Executable, bindparam, select, update
from sqlalchemy.orm import Session

from service.db.models import Counter, Episode

ELIGIBILITY = "eligibility"
DATABASE_TOKEN = "database_token"  # random, set once per database by migration 0009


def bump(
    session: Session, episodes: Iterable[str] = (), name: str = ELIGIBILITY, **values: object
) -> int:
    """Move the counter on; stamp `episodes` with the new value, setting `values` on them in
    the same statement (a status change and its stamp are one UPDATE). Returns it."""
    value = _advance(session, name)
    ids = list(episodes)
    # Statements on the connection, built once per set of columns (`_stamp`): they run on
    # every upload, claim and finish, where building them and the ORM's bookkeeping cost more
    # than the UPDATE itself (nothing here is held in the session).
    conn = session.connection()
    stmt = _stamp(tuple(sorted(values)))
    bound = {f"b_{k}": v for k, v in values.items()}
    for lo in range(0, len(ids), 500):
        conn.execute(stmt, {"b_ids": ids[lo : lo + 500], "b_seq": value, **bound})
    return value


@cache
def _stamp(columns: tuple[str, ...]) -> Executable:
    # Bound names differ from the columns': SQLAlchemy reserves those for its own VALUES.
    return (
        update(Episode)
        .where(Episode.id.in_(bindparam("b_ids", expanding=True)))
        .values(change_seq=bindparam("b_seq"), **{k: bindparam(f"b_{k}") for k in columns})
    )


def bump_each(
    session: Session, rows: Sequence[Mapping[str, object]], **values: object
) -> int | None:
    """`bump` where each episode also gets values of its own: `rows` hold "id" and the same
    further keys each; one counter step and one executemany UPDATE for all of them."""
    if not rows:
        return None
    value = _advance(session, ELIGIBILITY)
    stmt = _stamp_each(tuple(k for k in rows[0] if k != "id"), tuple(sorted(values)))
    shared = {"b_seq": value, **{f"b_{k}": v for k, v in values.items()}}
    session.connection().execute(
        stmt, [{**shared, **{f"b_{k}": v for k, v in r.items()}} for r in rows]
    )
    return value


@cache
def _stamp_each(own: tuple[str, ...], shared: tuple[str, ...]) -> Executable:
    return (
        update(Episode)
        .where(Episode.id == bindparam("b_id"))
        .values(change_seq=bindparam("b_seq"), **{k: bindparam(f"b_{k}") for k in own + shared})
    )


@cache
def _step() -> Executable:
    return (
        update(Counter)
        .where(Counter.name == bindparam("b_name"))
        .values(value=Counter.value + 1)
        .returning(Counter.value)
    )


def _advance(session: Session, name: str) -> int:
    session.flush()  # rows still pending in the session must exist before they are stamped
    value = session.connection().scalar(_step(), {"b_name": name})
    if value is None:
        session.add(Counter(name=name, value=1))
        session.flush()
        value = 1
    return int(value)


def current(session: Session, name: str = ELIGIBILITY) -> int:
    return int(session.scalar(select(Counter.value).where(Counter.name == name)) or 0)

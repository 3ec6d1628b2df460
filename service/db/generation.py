"""The eligibility generation: counters every writer that can change a mix's input bumps.

Uploads, claims, finished or failed jobs, reviews, flags and policy or mapping changes bump it
in their own transaction, and stamp the episodes they touched with the new value
(`episodes.change_seq`). Readers compare it with the generation their index was built at and
re-read only the episodes stamped above it.

Why that is safe: a bump is an UPDATE of one counter row, so it holds that row's lock until
commit. Writers on one row therefore commit in the order of its values, and a reader that sees
the row at G also sees every episode stamped from that row at or below G. The lock is held
from the bump to the commit, so a writer bumps last, after its other statements.

Stripes: on PostgreSQL, where writers run at once, one row would serialise every upload, claim
and finish on its lock for the length of a commit (bench/ingest_scale.py sampled 58 % of the
running statements waiting there with 4 workers). So there are STRIPES rows, `eligibility`
and `eligibility.1` … `eligibility.15`; each transaction bumps one picked at random, and row k
hands out only values ≡ k (mod STRIPES), so a stamp says which row it came from. A reader
keeps one mark per row (`marks`) and re-reads, per row that moved, the stamps of that row above
its mark (`after`; an expression index on `change_seq % 16` serves it, migration 0023). The
generation as one number (`current`) is the sum of the rows: it moves whenever any row moves,
and since each row only grows, two reads compare the same way by sum as row by row. SQLite
runs one writer at a time anyway: it keeps the one row.

Lock order, for every writer: job rows, then its counter row, then episode rows, then the rest.
An episode row is locked by an UPDATE of it and also by inserting a row that names it (a review,
a flag, a metric: the foreign key's share lock). So `bump` steps the counter, then stamps and
changes the episodes in one UPDATE; a review or a `worst_fraction` flag bumps before it inserts
its rows; a deletion locks the episode's jobs before it bumps, since deleting the episode deletes
them (the cascade) and a worker finishing one holds its job row first; the reaper skips a job a
worker holds. A worker flags a later twin of an episode it scored (service/episodes/neardup.py)
after its bump, and its near-duplicate signature bands' advisory locks come before the bump
(no writer holding a counter row waits for one). Two writers taking any two of these in
opposite order can deadlock, most of all on one counter row (tests/test_lock_order.py).
"""

from __future__ import annotations

import random
from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from typing import Any

from sqlalchemy import (
    ColumnElement,
    Executable,
    and_,
    bindparam,
    literal_column,
    or_,
    select,
    text,
    update,
)
from sqlalchemy.orm import Session

from service.db.models import Counter, Episode

ELIGIBILITY = "eligibility"
DATABASE_TOKEN = "database_token"  # random, set once per database by migration 0009
STRIPES = 16  # eligibility rows on PostgreSQL; migration 0023 creates them and the indexes

Marks = tuple[int, ...]  # each eligibility row's value, row 0 first


def stripes(session: Session) -> int:
    return STRIPES if session.get_bind().dialect.name == "postgresql" else 1


def stripe_names(count: int) -> list[str]:
    return [ELIGIBILITY, *(f"{ELIGIBILITY}.{k}" for k in range(1, count))]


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


@cache
def _stripe_step(count: int, k: int) -> Executable:
    # The next value ≡ k (mod count) above the row's; written out, since PostgreSQL must see
    # integer division (a bound divisor may arrive as numeric).
    return text(
        f"UPDATE counters SET value = (value / {count} + 1) * {count} + {k} "
        "WHERE name = :b_name RETURNING value"
    )


_STRIPE = "winnow_eligibility_stripe"  # Session.info key: the row this session bumps


def _pick(count: int) -> int:
    """The row a transaction bumps: at random, so concurrent writers rarely share one."""
    return random.randrange(count)


def _advance(session: Session, name: str) -> int:
    session.flush()  # rows still pending in the session must exist before they are stamped
    if name == ELIGIBILITY:
        count = stripes(session)
        # One row per session (our sessions are one transaction each): a transaction that
        # bumps twice (a reap of several jobs, then a claim) must not hold two rows' locks,
        # or two such transactions taking them in opposite order would deadlock.
        if _STRIPE not in session.info:
            session.info[_STRIPE] = _pick(count) if count > 1 else 0
        k = session.info[_STRIPE]
        name = stripe_names(count)[k]
        value = session.connection().scalar(_stripe_step(count, k), {"b_name": name})
        if value is None:  # a database whose rows were never made (migration 0023 makes them)
            session.add(Counter(name=name, value=count + k))
            session.flush()
            value = count + k
        return int(value)
    value = session.connection().scalar(_step(), {"b_name": name})
    if value is None:
        session.add(Counter(name=name, value=1))
        session.flush()
        value = 1
    return int(value)


def current(session: Session, name: str = ELIGIBILITY) -> int:
    if name == ELIGIBILITY:
        return sum(marks(session))
    return int(session.scalar(select(Counter.value).where(Counter.name == name)) or 0)


def marks(session: Session) -> Marks:
    """Each eligibility row's value now, in one read (0 for a row not made yet)."""
    names = stripe_names(stripes(session))
    values = dict(
        session.execute(select(Counter.name, Counter.value).where(Counter.name.in_(names))).all()
    )
    return tuple(int(values.get(n) or 0) for n in names)


def _stripe(column: Any, count: int) -> Any:
    # The modulus is written out so PostgreSQL matches the expression index (migration 0023).
    return column % literal_column(str(count))


def index_order(column: Any, count: int) -> list[Any]:
    """The columns of the index that serves `after`: order by them to walk it."""
    return [column] if count == 1 else [_stripe(column, count), column]


def after(column: Any, since: Marks, now: Marks) -> list[ColumnElement[bool]]:
    """One condition per eligibility row that moved from `since` to `now`: `column` (a
    change_seq) holds a stamp from that row above its mark in `since`. Empty: nothing moved."""
    count = len(since)
    if count == 1:
        return [column > since[0]] if now[0] > since[0] else []
    stripe = _stripe(column, count)
    return [
        and_(stripe == k, column > mark)
        for k, (mark, moved) in enumerate(zip(since, now, strict=True))
        if moved > mark
    ]


def any_after(column: Any, since: Marks, now: Marks) -> ColumnElement[bool] | None:
    conds = after(column, since, now)
    return or_(*conds) if conds else None

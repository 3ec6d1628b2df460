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

from sqlalchemy import bindparam, select, update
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
    # Statements on the connection: they run on every upload, claim and finish, and the ORM's
    # bookkeeping would cost more than the UPDATE itself (nothing here is held in the session).
    conn = session.connection()
    for lo in range(0, len(ids), 500):
        conn.execute(
            update(Episode)
            .where(Episode.id.in_(ids[lo : lo + 500]))
            .values(change_seq=value, **values)
        )
    return value


def bump_each(
    session: Session, rows: Sequence[Mapping[str, object]], **values: object
) -> int | None:
    """`bump` where each episode also gets values of its own: `rows` hold "id" and the same
    further keys each; one counter step and one executemany UPDATE for all of them."""
    if not rows:
        return None
    value = _advance(session, ELIGIBILITY)
    own = [k for k in rows[0] if k != "id"]
    # Bound names differ from the columns': SQLAlchemy reserves those for its own VALUES.
    stmt = (
        update(Episode)
        .where(Episode.id == bindparam("b_id"))
        .values(change_seq=value, **values, **{k: bindparam(f"b_{k}") for k in own})
    )
    session.connection().execute(stmt, [{f"b_{k}": v for k, v in r.items()} for r in rows])
    return value


def _advance(session: Session, name: str) -> int:
    session.flush()  # rows still pending in the session must exist before they are stamped
    value = session.connection().scalar(
        update(Counter)
        .where(Counter.name == name)
        .values(value=Counter.value + 1)
        .returning(Counter.value)
    )
    if value is None:
        session.add(Counter(name=name, value=1))
        session.flush()
        value = 1
    return int(value)


def current(session: Session, name: str = ELIGIBILITY) -> int:
    return int(session.scalar(select(Counter.value).where(Counter.name == name)) or 0)

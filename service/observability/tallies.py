"""The counts /metrics reports, kept by triggers (migration 0020) instead of scanned.

Writers append one `tally_deltas` row per change of a job or an episode; nothing is updated
in place, so concurrent writers never wait on a counter row. A reader sums the folded
`tallies` and the deltas since, in one statement (one snapshot). When more than `FOLD_AT`
deltas have piled up, the reader folds them into `tallies`, and every worker folds them each
third of a lease; on PostgreSQL the rows deleted are exactly the rows added (one statement),
so a writer committing meanwhile is folded next time, never lost, and an advisory lock keeps
two processes from folding at once.
"""

from __future__ import annotations

from sqlalchemy import func, literal, select, text, union_all
from sqlalchemy.orm import Session, sessionmaker

from service.db.engine import reading, transaction
from service.db.models import Tally, TallyDelta

FOLD_AT = 5_000
_FOLD_LOCK = 0x7A11_1E5  # pg_try_advisory_xact_lock key


def read(session: Session) -> tuple[dict[str, float], int]:
    """(name -> total, how many deltas are not folded yet)."""
    parts = union_all(
        select(Tally.name, Tally.value, literal(0).label("n")),
        select(TallyDelta.name, TallyDelta.value, literal(1).label("n")),
    ).subquery()
    rows = session.execute(
        select(parts.c.name, func.sum(parts.c.value), func.sum(parts.c.n)).group_by(parts.c.name)
    ).all()
    return {name: float(v or 0.0) for name, v, _ in rows}, sum(int(n or 0) for *_, n in rows)


def fold(session: Session) -> None:
    """Move the deltas into the totals (inside the caller's write transaction)."""
    if session.get_bind().dialect.name == "postgresql":
        if not session.scalar(text("SELECT pg_try_advisory_xact_lock(:k)"), {"k": _FOLD_LOCK}):
            return  # another replica is folding
        session.execute(
            text(
                "WITH moved AS (DELETE FROM tally_deltas RETURNING name, value) "
                "INSERT INTO tallies (name, value) SELECT name, sum(value) FROM moved "
                "GROUP BY name ON CONFLICT (name) DO UPDATE SET value = tallies.value + "
                "excluded.value"
            )
        )
        return
    # SQLite: one writer at a time, so the two statements see the same rows.
    top = session.scalar(select(func.max(TallyDelta.id)))
    if top is None:
        return
    session.execute(
        text(
            "INSERT INTO tallies (name, value) SELECT name, sum(value) FROM tally_deltas "
            "WHERE id <= :top GROUP BY name ON CONFLICT (name) DO UPDATE SET value = "
            "tallies.value + excluded.value"
        ),
        {"top": top},
    )
    session.execute(text("DELETE FROM tally_deltas WHERE id <= :top"), {"top": top})


def current(factory: sessionmaker[Session]) -> dict[str, float]:
    """The totals now, folding first when the deltas have piled up."""
    with reading(factory) as s:
        totals, pending = read(s)
    if pending > FOLD_AT:
        with transaction(factory) as s:
            fold(s)
    return totals

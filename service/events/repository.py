"""Append events (inside the transaction of the change they describe) and read them by id."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import delete, func, insert, select, update
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import Counter, Event
from service.db.types import utcnow

KINDS = ("uploaded", "scored", "flagged", "failed", "reviewed", "edited", "deleted")


def emit(session: Session, kind: str, episode_id: str, dataset: str, **data: Any) -> None:
    emit_many(session, [(kind, episode_id, dataset, data)])


def emit_many(session: Session, events: list[tuple[str, str, str, dict[str, Any]]]) -> None:
    """Events, (kind, episode id, dataset, data) each, in one Core executemany: no ORM object
    to track for rows nobody reads back in this transaction."""
    if events:
        session.flush()  # what they name, if still pending in the session, goes first
        now = utcnow()
        session.connection().execute(
            insert(Event),
            [
                {"kind": k, "episode_id": e, "dataset": d, "data": data, "created_at": now}
                for k, e, d, data in events
            ],
        )


def after(session: Session, last_id: int, limit: int = 500) -> list[Event]:
    return list(
        session.scalars(select(Event).where(Event.id > last_id).order_by(Event.id).limit(limit))
    )


def latest_id(session: Session) -> int:
    return int(session.scalar(select(Event.id).order_by(Event.id.desc()).limit(1)) or 0)


PRUNED = "events_pruned_through"  # counter: every event with an id at or below it is gone
PRUNE_BATCH = 10_000


def pruned_through(session: Session) -> int:
    return generation.current(session, PRUNED)


def prune(session: Session, *, older_than: dt.datetime, keep: int) -> int:
    """Remove events older than `older_than` and all but the newest `keep`, at most
    PRUNE_BATCH a call (a bounded transaction; the next call takes the rest). Returns how
    many went."""
    newest = latest_id(session)
    by_count = newest - keep
    by_age = int(
        session.scalar(select(func.max(Event.id)).where(Event.created_at < older_than)) or 0
    )
    cut = max(by_count, by_age)
    done = pruned_through(session)
    if cut <= done:
        return 0
    cut = min(cut, done + PRUNE_BATCH)
    result = session.execute(delete(Event).where(Event.id <= cut))
    # The row exists from migration 0015; `<` keeps two pruners from moving it backwards.
    session.execute(
        update(Counter).where(Counter.name == PRUNED, Counter.value < cut).values(value=cut)
    )
    return int(result.rowcount or 0)  # type: ignore[attr-defined]

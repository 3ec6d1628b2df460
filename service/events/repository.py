"""Append events (inside the transaction of the change they describe) and read them by id."""

from __future__ import annotations

from typing import Any

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from service.db.models import Event
from service.db.types import utcnow

KINDS = ("uploaded", "scored", "flagged", "failed", "reviewed", "edited", "deleted")


def emit(session: Session, kind: str, episode_id: str, dataset: str, **data: Any) -> None:
    # A Core insert: no ORM object to track for a row nobody reads back in this transaction.
    session.execute(
        insert(Event).values(
            kind=kind, episode_id=episode_id, dataset=dataset, data=data, created_at=utcnow()
        )
    )


def after(session: Session, last_id: int, limit: int = 500) -> list[Event]:
    return list(
        session.scalars(select(Event).where(Event.id > last_id).order_by(Event.id).limit(limit))
    )


def latest_id(session: Session) -> int:
    return int(session.scalar(select(Event.id).order_by(Event.id.desc()).limit(1)) or 0)

"""Resumable uploads' rows: the durable offset, expiry and outcome of each tus upload."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from service.db.models import ResumableUpload


def get(session: Session, upload_id: str) -> ResumableUpload | None:
    return session.get(ResumableUpload, upload_id)


def add(
    session: Session,
    *,
    upload_id: str,
    api_key_id: str,
    length: int,
    meta: dict[str, Any],
    created_at: dt.datetime,
    expires_at: dt.datetime,
) -> None:
    session.add(
        ResumableUpload(
            id=upload_id,
            api_key_id=api_key_id,
            length=length,
            received=0,
            meta=meta,
            created_at=created_at,
            expires_at=expires_at,
        )
    )


def remove(session: Session, upload_ids: list[str]) -> None:
    session.execute(delete(ResumableUpload).where(ResumableUpload.id.in_(upload_ids)))


def advance(session: Session, upload_id: str, start: int, end: int, expires: dt.datetime) -> None:
    """Move the durable offset from `start` to `end` (a no-op if another request moved it)."""
    session.execute(
        update(ResumableUpload)
        .where(ResumableUpload.id == upload_id, ResumableUpload.received == start)
        .values(received=end, expires_at=expires)
    )


def finished(
    session: Session, upload_id: str, episode_id: str | None, error: str | None, length: int
) -> None:
    session.execute(
        update(ResumableUpload)
        .where(ResumableUpload.id == upload_id)
        .values(episode_id=episode_id, error=error, received=length)
    )


def expired(session: Session, now: dt.datetime) -> list[str]:
    return list(session.scalars(select(ResumableUpload.id).where(ResumableUpload.expires_at < now)))


def all_ids(session: Session) -> set[str]:
    return set(session.scalars(select(ResumableUpload.id)))

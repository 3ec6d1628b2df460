"""Stored manifests: the exact bytes served, zstd-compressed, by content address."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from service.db.models import Mix


def stored(session: Session, mix_id: str) -> bytes | None:
    row = session.get(Mix, mix_id)
    return None if row is None else row.body


def add(
    session: Session, mix_id: str, params: dict[str, Any], n: int, body: bytes, created_by: str
) -> None:
    session.add(Mix(id=mix_id, params=params, n=n, body=body, created_by=created_by))

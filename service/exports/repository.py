"""Export rows: add, read, progress, finish. Nothing commits."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.db.models import Export
from service.db.types import utcnow


def get(session: Session, export_id: str) -> Export | None:
    return session.get(Export, export_id)


def of_mix(session: Session, mix_id: str) -> list[Export]:
    return list(
        session.scalars(select(Export).where(Export.mix_id == mix_id).order_by(Export.created_at))
    )


def progress(session: Session, export_id: str, done: int, total: int) -> None:
    session.execute(
        update(Export).where(Export.id == export_id).values(done=done, total=total, state="running")
    )


def finish(session: Session, export_id: str, **values: Any) -> None:
    session.execute(
        update(Export).where(Export.id == export_id).values(finished_at=utcnow(), **values)
    )


def shas_in_use(session: Session, hashes: Sequence[str]) -> set[str]:
    """Which of `hashes` an export's archive is (the orphan sweep keeps those)."""
    if not hashes:
        return set()
    rows = session.scalars(select(Export.sha256).where(Export.sha256.in_(list(hashes))))
    return {r for r in rows if r}

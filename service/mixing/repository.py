"""Stored manifests: the exact bytes served, zstd-compressed, by content address."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db.models import Episode, Mix
from service.episodes.audit import LABELS


def stored(session: Session, mix_id: str) -> Mix | None:
    return session.get(Mix, mix_id)


def add(
    session: Session,
    mix_id: str,
    params: dict[str, Any],
    n: int,
    body: bytes,
    created_by: str,
    edit_seq: int,
) -> None:
    session.add(
        Mix(id=mix_id, params=params, n=n, body=body, created_by=created_by, edit_seq=edit_seq)
    )


def labels_of(session: Session, episode_ids: list[str]) -> dict[str, dict[str, Any]]:
    """The current labels of the episodes that still exist among `episode_ids`."""
    out: dict[str, dict[str, Any]] = {}
    cols = [getattr(Episode, name) for name in LABELS]
    for lo in range(0, len(episode_ids), 500):
        rows = session.execute(
            select(Episode.id, *cols).where(Episode.id.in_(episode_ids[lo : lo + 500]))
        )
        for eid, *values in rows:
            out[eid] = dict(zip(LABELS, values, strict=True))
    return out

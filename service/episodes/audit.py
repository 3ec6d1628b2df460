"""Episode edit queries: record a change or a deletion, read an episode's history, and what
changed after a label revision (for stored manifests). Nothing here commits.

Every row is kept forever, so the labels an episode had at any revision can be recovered:
walk back the edits made after it (`labels_at`).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import Any

from sqlalchemy import func, insert, select
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import EpisodeEdit
from service.db.types import utcnow

DELETED = "deleted"  # the field of a deletion's row
LABELS = ("dataset", "task", "success", "embodiment", "robot_id", "operator")


def record(
    session: Session,
    episode_id: str,
    dataset: str,
    changes: Sequence[tuple[str, Any, Any]],
    *,
    note: str,
    editor: str,
    seq: int,
) -> None:
    """One row per (field, previous, value) in `changes`, all stamped with generation `seq`."""
    now = utcnow()
    rows = [
        {
            "episode_id": episode_id,
            "dataset": dataset,
            "field": name,
            "previous": previous,
            "value": value,
            "note": note,
            "editor": editor,
            "change_seq": seq,
            "created_at": now,
        }
        for name, previous, value in changes
    ]
    if rows:
        session.execute(insert(EpisodeEdit), rows)


def history(session: Session, episode_id: str) -> list[EpisodeEdit]:
    return list(
        session.scalars(
            select(EpisodeEdit).where(EpisodeEdit.episode_id == episode_id).order_by(EpisodeEdit.id)
        )
    )


def revision(session: Session, datasets: Collection[str] | None = None) -> int:
    """The newest edit (of episodes now in `datasets`, or deleted from them); 0 for none."""
    q = select(func.max(EpisodeEdit.id))
    if datasets is not None:
        if not datasets:
            return 0
        q = q.where(EpisodeEdit.dataset.in_(sorted(datasets)))
    return int(session.scalar(q) or 0)


def departures(
    session: Session, since: generation.Marks, now: generation.Marks
) -> list[tuple[str, str]]:
    """(episode id, dataset it left) for moves and deletions stamped above `since` by the
    eligibility rows that moved on to `now` (service/db/generation.py)."""
    stamped = generation.any_after(EpisodeEdit.change_seq, since, now)
    if stamped is None:
        return []
    rows = session.execute(
        select(EpisodeEdit.episode_id, EpisodeEdit.field, EpisodeEdit.dataset, EpisodeEdit.previous)
        .where(stamped)
        .where(EpisodeEdit.field.in_(("dataset", DELETED)))
        .order_by(EpisodeEdit.id)
    ).all()
    return [(eid, ds if name == DELETED else str(prev)) for eid, name, ds, prev in rows]


def after(session: Session, revision: int, limit: int | None = None) -> list[EpisodeEdit]:
    """Edits and deletions newer than `revision`, oldest first."""
    q = select(EpisodeEdit).where(EpisodeEdit.id > revision).order_by(EpisodeEdit.id)
    return list(session.scalars(q if limit is None else q.limit(limit)))


def deleted_after(session: Session, revision: int) -> set[str]:
    """Ids of the episodes deleted after `revision`."""
    rows = session.scalars(
        select(EpisodeEdit.episode_id).where(
            EpisodeEdit.id > revision, EpisodeEdit.field == DELETED
        )
    )
    return set(rows)


def labels_at(current: dict[str, Any], later: Sequence[EpisodeEdit]) -> dict[str, Any]:
    """An episode's labels as they were before `later` (its edits after a revision, oldest
    first): each field takes the `previous` of its first later edit."""
    out = dict(current)
    seen: set[str] = set()
    for edit in later:
        if edit.field in LABELS and edit.field not in seen:
            out[edit.field] = edit.previous
            seen.add(edit.field)
    return out

"""Changing episodes after upload: label edits (one or in bulk), bulk reviews and deletion,
each recorded in the audit trail (service/episodes/audit.py).

What follows an edit, in the same transaction: the eligibility generation moves (mixes see
the change at once), a move carries the episode's metrics, vectors and reviews to the new
dataset and, like a change of task or success, queues a rescore so the new dataset's policy
and mapping judge it. Labels set here are kept when a rescore re-derives labels from the
file's records (their source becomes `edit`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from service.auth.repository import names_of
from service.curation import repository as reviews
from service.datasets.statistics import flag_condition, judgements
from service.db import generation, locks
from service.db.engine import reading, transaction
from service.db.models import Episode, EpisodeEdit, EpisodeMetric, EpisodeVector, Review
from service.episodes import audit, repository
from service.episodes.flags import BUILTIN_REASONS
from service.episodes.schemas import (
    BulkOut,
    DeleteOut,
    EditOut,
    EpisodeFilterIn,
)
from service.errors import Unprocessable
from service.events.repository import emit
from service.ingest.metadata import EDIT
from service.jobs import queue
from service.runtime import Runtime
from service.storage.blobs import storage_errors

BULK_MAX = 10_000  # episodes one bulk request may touch: one transaction, bounded
RESCORE_ON = frozenset({"dataset", "task", "success"})  # labels the scorers read
_PAGE = 1000


def patch(rt: Runtime, episode_id: str, changes: dict[str, Any], note: str, editor: str) -> None:
    with transaction(rt.factory) as s:
        episode = repository.require(s, episode_id)
        _apply(s, rt, [episode], changes, note, editor)


def bulk(
    rt: Runtime,
    where: EpisodeFilterIn,
    changes: dict[str, Any],
    note: str,
    editor: str,
    *,
    dry_run: bool,
) -> BulkOut:
    if not changes:
        raise Unprocessable("set names no label to change")
    with reading(rt.factory) if dry_run else transaction(rt.factory) as s:
        matched = _matching(s, where)
        touched = [e for e in matched if _diff(e, changes)]
        if not dry_run:
            _apply(s, rt, touched, changes, note, editor)
    return BulkOut(
        matched=len(matched),
        changed=0 if dry_run else len(touched),
        episode_ids=[e.id for e in touched],
        dry_run=dry_run,
    )


def bulk_review(
    rt: Runtime, where: EpisodeFilterIn, verdict: str, note: str, reviewer: str, *, dry_run: bool
) -> BulkOut:
    """One verdict for every matched episode whose latest verdict differs."""
    with reading(rt.factory) if dry_run else transaction(rt.factory) as s:
        matched = _matching(s, where)
        current = repository.verdicts_of(s, [e.id for e in matched])
        touched = [e for e in matched if current.get(e.id) != verdict]
        if not dry_run:
            added = {r.episode_id for r in reviews.add_many(s, touched, verdict, note, reviewer)}
            touched = [e for e in touched if e.id in added]  # less any deleted meanwhile
    return BulkOut(
        matched=len(matched),
        changed=0 if dry_run else len(touched),
        episode_ids=[e.id for e in touched],
        dry_run=dry_run,
    )


def delete(rt: Runtime, episode_id: str, note: str, editor: str) -> DeleteOut:
    """Remove the episode's rows (its metrics, flags, vectors, jobs and reviews go with it)
    and record what it was; then its blob, unless another episode's row names the bytes."""
    with transaction(rt.factory) as s:
        # Its jobs' rows first: deleting the episode deletes them (the cascade), and a worker
        # finishing one holds its row before it takes the counter (service/db/generation.py).
        queue.lock_jobs_of(s, episode_id)
        episode = repository.require(s, episode_id)
        was = {
            **{name: getattr(episode, name) for name in audit.LABELS},
            "sha256": episode.sha256,
            "size_bytes": episode.size_bytes,
            "status": episode.status,
            "created_at": episode.created_at.isoformat(),
            "uploaded_by": episode.uploaded_by,
            "verdict": repository.verdicts_of(s, [episode.id]).get(episode.id),
        }
        seq = generation.bump(s)  # the row goes: nothing to stamp, the audit row carries it
        deletion = [(audit.DELETED, was, None)]
        audit.record(s, episode.id, episode.dataset, deletion, note=note, editor=editor, seq=seq)
        emit(s, "deleted", episode.id, episode.dataset, sha256=episode.sha256)
        sha = episode.sha256
        s.delete(episode)
    # After the commit, so a failure here leaves an unreferenced blob, never a row without
    # one; checked and removed in turn with uploads of the same bytes (service/db/locks.py):
    # one that commits first keeps the blob, one that commits after finds it gone and
    # publishes its staged copy again.
    with transaction(rt.factory) as s:
        locks.blob(s, sha, exclusive=True)
        removed = repository.by_sha(s, sha) is None
        if removed:
            with storage_errors("removing the deleted episode's file"):
                rt.blobs.delete(sha)
    with reading(rt.factory) as s:
        row = audit.history(s, episode_id)[-1]
        out = _edit_out(s, [row])[0]
    return DeleteOut(episode_id=episode_id, deleted=True, blob_removed=removed, edit=out)


def history(rt: Runtime, episode_id: str) -> list[EditOut]:
    """Every change of the episode, deletion included: the trail outlives the episode."""
    with reading(rt.factory) as s:
        rows = audit.history(s, episode_id)
        if not rows:
            repository.require(s, episode_id)  # a 404 for an id that never existed
        return _edit_out(s, rows)


def _edit_out(s: Session, rows: Sequence[EpisodeEdit]) -> list[EditOut]:
    names = names_of(s, {r.editor for r in rows})
    return [
        EditOut.model_validate(r).model_copy(update={"editor_name": names.get(r.editor, "")})
        for r in rows
    ]


def _diff(episode: Episode, changes: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    return [
        (name, getattr(episode, name), value)
        for name, value in changes.items()
        if getattr(episode, name) != value
    ]


def _apply(
    s: Session,
    rt: Runtime,
    episodes: Sequence[Episode],
    changes: dict[str, Any],
    note: str,
    editor: str,
) -> None:
    diffs = {e.id: _diff(e, changes) for e in episodes}
    touched = [e for e in episodes if diffs[e.id]]
    if not touched:
        return
    seq = generation.bump(s, [e.id for e in touched])
    moved: list[str] = []
    rescore: list[str] = []
    for episode in touched:
        diff = diffs[episode.id]
        for name, _previous, value in diff:
            setattr(episode, name, value)
        extra = dict(episode.extra or {})
        sources = dict(extra.get("label_sources") or {})
        sources.update({name: EDIT for name, _p, _v in diff if name != "dataset"})
        extra["label_sources"] = sources
        episode.extra = extra
        audit.record(s, episode.id, episode.dataset, diff, note=note, editor=editor, seq=seq)
        names = {name for name, _p, _v in diff}
        if "dataset" in names:
            moved.append(episode.id)
        if names & RESCORE_ON:
            rescore.append(episode.id)
        emit(
            s,
            "edited",
            episode.id,
            episode.dataset,
            changes={name: value for name, _p, value in diff},
        )
    s.flush()
    for episode_id in moved:
        dataset = next(e.dataset for e in touched if e.id == episode_id)
        # The copies of the dataset that let statistics read one index range.
        for table in (EpisodeMetric, EpisodeVector, Review):
            s.execute(
                update(table)
                .where(table.episode_id == episode_id)
                .values(dataset=dataset)
                .execution_options(synchronize_session=False)
            )
    if rescore:
        queue.enqueue_rescore(s, max_attempts=rt.settings.max_attempts, episode_ids=rescore)


def _matching(s: Session, where: EpisodeFilterIn) -> list[Episode]:
    """The episodes `where` selects, in upload order; at most BULK_MAX."""
    criteria = where.model_dump(exclude_none=True)
    if not criteria:
        raise Unprocessable(
            "the filter selects every episode; name at least one criterion (ids, dataset, ...)"
        )
    f = repository.EpisodeFilter(
        ids=tuple(where.ids or ()),
        dataset=tuple(where.dataset or ()),
        status=tuple(where.status or ()),
        embodiment=tuple(where.embodiment or ()),
        robot_id=tuple(where.robot_id or ()),
        task=where.task,
        success=None if where.success in (None, "unknown") else where.success == "true",
        success_unknown=where.success == "unknown",
        reviewed=where.reviewed,
    )
    reasons = tuple(where.reason or ())
    if reasons:
        unknown = set(reasons) - BUILTIN_REASONS - repository.known_reasons(s)
        if unknown:
            raise Unprocessable(f"unknown flag reason(s) {', '.join(sorted(unknown))}")
    if reasons or where.flagged is not None:
        judged = judgements(s, f.dataset or None)
        f = dataclasses.replace(
            f, flags=flag_condition(reasons, judged), flagged=where.flagged is not False
        )
    out: list[Episode] = []
    after: str | None = None
    while True:
        rows = repository.list_page(s, f, after=after, limit=_PAGE)
        out += [e for e, _v in rows]
        if len(out) > BULK_MAX:
            raise Unprocessable(
                f"the filter matches more than {BULK_MAX:,} episodes; narrow it "
                "(one bulk request is one transaction)"
            )
        if len(rows) < _PAGE:
            return out
        after = rows[-1][0].id

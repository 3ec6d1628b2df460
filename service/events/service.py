"""Event reads for the SSE stream: the events after an id, as (id, kind, JSON data)."""

from __future__ import annotations

import datetime as dt

from service.db.engine import reading, transaction
from service.db.types import utcnow
from service.errors import Gone
from service.events import repository
from service.events.schemas import EventData
from service.runtime import Runtime


def after(rt: Runtime, last: int) -> list[tuple[int, str, str]]:
    with reading(rt.factory) as s:
        return [
            (
                e.id,
                e.kind,
                EventData(
                    episode_id=e.episode_id,
                    dataset=e.dataset,
                    at=e.created_at.isoformat(),
                    **e.data,
                ).model_dump_json(),
            )
            for e in repository.after(s, last)
        ]


def start(rt: Runtime, after_id: int) -> int:
    """`after_id`, checked against the retention window: resuming from before the oldest kept
    event would silently skip the removed ones, so it is a 410 that says what to do."""
    with reading(rt.factory) as s:
        gone = repository.pruned_through(s)
    if after_id < gone:
        raise Gone(
            f"events up to id {gone} are no longer kept (the retention window: "
            f"WINNOW_EVENT_RETENTION_SECONDS={rt.settings.event_retention_seconds}, "
            f"WINNOW_EVENT_RETENTION_COUNT={rt.settings.event_retention_count}); re-read the "
            f"state you need (GET /episodes) and resume with ?since={gone}",
            detail={"requested_after": after_id, "oldest_resumable_after": gone},
        )
    return after_id


def prune(rt: Runtime) -> int:
    """Apply the retention window once (a bounded batch); returns the events removed."""
    cutoff = utcnow() - dt.timedelta(seconds=rt.settings.event_retention_seconds)
    with transaction(rt.factory) as s:
        return repository.prune(s, older_than=cutoff, keep=rt.settings.event_retention_count)


def latest(rt: Runtime) -> int:
    with reading(rt.factory) as s:
        return repository.latest_id(s)

"""Event reads for the SSE stream: the events after an id, as (id, kind, JSON data)."""

from __future__ import annotations

from service.db.engine import reading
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


def latest(rt: Runtime) -> int:
    with reading(rt.factory) as s:
        return repository.latest_id(s)

"""The shape of one server-sent event's `data:` line (`GET /events`).

The episode, its dataset and when, plus what the kind carries: `uploaded` its `size_bytes`,
`scored` and `flagged` the flag `reasons`, `failed` the `error`, `reviewed` the `verdict` and
`previous` one.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class EventData(BaseModel):
    model_config = ConfigDict(extra="allow")  # the kind's own fields

    episode_id: str
    dataset: str
    at: str  # ISO 8601, UTC

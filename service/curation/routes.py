"""`POST /episodes/{id}/review` and `GET /episodes/{id}/reviews`."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel, Field

from service.api.deps import Reader, Reviewer, RuntimeDep
from service.curation import repository
from service.db.engine import reading, transaction
from service.db.models import Episode, Review
from service.errors import NotFound

router = APIRouter(tags=["curation"])


class ReviewIn(BaseModel):
    verdict: Literal["keep", "drop"] = Field(description="overrides the automatic flags for mixing")
    note: str = Field("", max_length=4000)


class ReviewOut(BaseModel):
    id: int
    episode_id: str
    verdict: str
    previous: str | None
    note: str
    reviewer: str
    created_at: dt.datetime

    @classmethod
    def of(cls, r: Review) -> ReviewOut:
        return cls(
            id=r.id,
            episode_id=r.episode_id,
            verdict=r.verdict,
            previous=r.previous,
            note=r.note,
            reviewer=r.reviewer,
            created_at=r.created_at,
        )


@router.post("/episodes/{episode_id}/review", response_model=ReviewOut, status_code=201)
def review(rt: RuntimeDep, key: Reviewer, episode_id: str, body: ReviewIn) -> ReviewOut:
    """Record a verdict; the history keeps who decided what, when, and what it replaced."""
    with transaction(rt.factory) as s:
        episode = s.get(Episode, episode_id)
        if episode is None:
            raise NotFound(f"no episode {episode_id!r}")
        return ReviewOut.of(repository.add(s, episode, body.verdict, body.note, key.id))


@router.get("/episodes/{episode_id}/reviews", response_model=list[ReviewOut])
def reviews(rt: RuntimeDep, _: Reader, episode_id: str) -> list[ReviewOut]:
    with reading(rt.factory) as s:
        if s.get(Episode, episode_id) is None:
            raise NotFound(f"no episode {episode_id!r}")
        return [ReviewOut.of(r) for r in repository.history(s, episode_id)]

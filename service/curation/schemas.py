"""Request and response shapes of the curation API: reviews, worklists, spot checks."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from service.api.params import TextIn


class ReviewIn(TextIn):
    verdict: Literal["keep", "drop"] = Field(description="overrides the automatic flags for mixing")
    note: str = Field("", max_length=4000)


class ReviewOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)  # ReviewOut.model_validate(row)

    id: int
    episode_id: str
    verdict: str
    previous: str | None
    note: str
    reviewer: str = Field(description="the API key id of the reviewer")
    reviewer_name: str = Field("", description="that key's name")
    created_at: dt.datetime


class Ranked(BaseModel):
    episode_id: str
    quality: float


class WorstOut(BaseModel):
    dataset: str
    fraction: float
    episodes: list[Ranked]
    flagged: int = Field(0, description="with POST: episodes now flagged worst_fraction")


class SpotCheckIn(BaseModel):
    fraction: float = Field(0.05, gt=0, le=1, description="share of scored episodes to review")
    seed: int = Field(0, ge=0, le=2**31 - 1)


class Confusion(BaseModel):
    flagged_dropped: int
    flagged_kept: int
    unflagged_dropped: int
    unflagged_kept: int


class SpotCheckOut(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: int
    dataset: str
    fraction: float
    seed: int
    episode_ids: list[str]
    total: int
    reviewed: int
    remaining: list[str] = Field(description="sampled episodes without a verdict yet")
    confusion: Confusion
    agreement: float | None = Field(description="share of reviews where flagged == dropped")
    flag_precision: float | None
    flag_recall: float | None

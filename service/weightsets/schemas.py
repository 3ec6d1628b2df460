"""Request and response shapes of the weight-set API."""

from __future__ import annotations

import datetime as dt
import math
import re
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.api.params import TextIn

MAX_WEIGHT = 1e15  # relative weights: their sum must stay finite
GROUP_KEY = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_group_by(value: str) -> str:
    """dataset, task, embodiment, robot_id, operator, or a metadata key (letters, digits,
    `_ . -`, at most 64)."""
    if not GROUP_KEY.match(value):
        raise ValueError(
            f"group_by must be dataset, task, embodiment, robot_id, operator or a metadata key "
            f"(letters, digits, _ . -), got {value!r}"
        )
    return value


class WeightSetIn(TextIn):
    model_config = ConfigDict(extra="forbid")

    group_by: str = Field("dataset", description="what the weights' keys name")
    weights: dict[str, float] = Field(
        description="group -> weight (>= 0; normalised over the eligible groups when used)",
        min_length=1,
        max_length=100_000,
    )
    source: str = Field("", max_length=2000, description="where the weights come from")
    notes: str = Field("", max_length=10_000)

    @field_validator("group_by")
    @classmethod
    def _group_by(cls, v: str) -> str:
        return check_group_by(v)

    @field_validator("weights")
    @classmethod
    def _weights(cls, v: dict[str, float]) -> dict[str, float]:
        bad = sorted(k for k, w in v.items() if not math.isfinite(w) or w < 0 or w > MAX_WEIGHT)
        if bad:
            raise ValueError(
                f"weights must be finite, >= 0 and <= {MAX_WEIGHT:g}: {', '.join(bad[:10])}"
            )
        if not any(w > 0 for w in v.values()):
            raise ValueError("at least one weight must be > 0")
        if any(len(k) > 500 for k in v):
            raise ValueError("a group name is longer than 500 characters")
        return v


class WeightSetOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    name: str
    version: int
    group_by: str
    weights: dict[str, float]
    normalized: dict[str, float] = Field(description="the weights divided by their sum")
    source: str
    notes: str
    provenance: dict[str, Any] | None
    created_by: str
    created_at: dt.datetime


class LearnIn(TextIn):
    model_config = ConfigDict(extra="forbid")

    group_by: str = Field("dataset", description="the groups to weigh")
    steps: int = Field(50, ge=1, le=1000, description="exponentiated-gradient steps")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="episode sample and data split")
    datasets: list[str] = Field(default_factory=list, description="only these (default: all)")
    notes: str = Field("", max_length=10_000)

    @field_validator("group_by")
    @classmethod
    def _group_by(cls, v: str) -> str:
        return check_group_by(v)


class LearnJobOut(BaseModel):
    id: int
    name: str = Field(description="the weight set it writes")
    state: str = Field(description="queued, running, done or failed")
    attempts: int
    error: str | None
    result: dict[str, Any] | None = Field(description="when done: {weight_set, version}")
    created_at: dt.datetime
    finished_at: dt.datetime | None
    links: dict[str, str]

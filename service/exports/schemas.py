"""Export requests and answers."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.api.params import TextIn

Format = Literal["lerobot-v3", "lerobot-v2.1", "hdf5"]


class ExportIn(TextIn):
    model_config = ConfigDict(extra="forbid")  # a misspelt option is a 422, not ignored

    format: Format = Field(
        description="lerobot-v3 (LeRobot 0.4+), lerobot-v2.1 (openpi, GR00T), hdf5 (robomimic)"
    )
    trim: bool = Field(True, description="drop each episode's idle head and tail (its keep range)")
    fps: int | None = Field(
        None,
        ge=1,
        le=1000,
        description="resample every stream to this rate; by default the action stream's own "
        "clock is kept and a stream that cannot be aligned to it is reported",
    )
    validation: float = Field(
        0.0, ge=0.0, lt=1.0, description="fraction of episodes held out as a validation split"
    )
    split_by: str = Field(
        "robot_id",
        min_length=1,
        max_length=200,
        description="the grouping key no group of which lands on both sides: robot_id, "
        "operator, dataset, task, embodiment, or a metadata key",
    )
    split_seed: int = Field(0, ge=0, le=2**31 - 1)
    cameras: list[Annotated[str, Field(min_length=1, max_length=500)]] | None = Field(
        None,
        max_length=64,
        description="camera topics to include; by default every topic with an image schema, "
        "[] for none",
    )
    flagged_weight: float = Field(
        1.0,
        ge=0.0,
        le=1.0,
        description="the per-frame weight of a flagged episode no curator has reviewed "
        "(a reviewed one, and a clean one, weigh 1)",
    )


class ExportOut(BaseModel):
    id: str
    mix_id: str
    format: str
    options: dict[str, Any]
    state: str  # queued, running, done, failed
    progress: dict[str, int]  # done, total (episodes)
    sha256: str | None = None
    size_bytes: int | None = None
    report: dict[str, Any] | None = None
    error: str | None = None
    created_at: dt.datetime
    finished_at: dt.datetime | None = None
    links: dict[str, str]

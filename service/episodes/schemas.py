"""Response shapes of the episode API."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, Field

from service.db.models import Episode, EpisodeMetric


class MetricOut(BaseModel):
    value: float | None
    scorer: str
    scorer_version: str


class FlagOut(BaseModel):
    reason: str
    value: float | None
    threshold: float | None
    detail: str = ""
    scorer_version: str = Field(description="scorer and policy version, or `relative`")
    relative: bool = Field(False, description="judged against the dataset's current statistics")


class ActionDimOut(BaseModel):
    dim: int
    name: str = Field("", description="the dimension's name (a joint, `linear.x`, `data[3]`)")
    min: float | None
    max: float | None
    mean: float | None
    std: float | None
    utilisation: float | None


class EpisodeOut(BaseModel):
    id: str
    status: str = Field(description="queued, scoring, scored or failed")
    sha256: str
    size_bytes: int
    dataset: str
    task: str
    embodiment: str
    success: bool | None = Field(description="null when the outcome is unknown")
    robot_id: str
    operator: str | None
    extra: dict[str, Any]
    metadata_records: list[dict[str, Any]] = Field(
        default_factory=list, description="every Metadata record of the file: {name, metadata}"
    )
    decoding: dict[str, Any] | None = Field(
        None,
        description="per role, what was scored: topic, field, schema, rule, dimension names, "
        "clock fields left out, notes on ambiguous dimensions",
    )
    error: str | None = Field(description="why scoring failed, when status is failed")
    created_at: dt.datetime
    scored_at: dt.datetime | None
    metrics: dict[str, MetricOut]
    flags: list[FlagOut]
    verdict: str | None = Field(
        None, description="the latest curator verdict (keep or drop); it overrides the flags"
    )
    links: dict[str, str]
    actions: list[ActionDimOut] | None = Field(
        None, description="per action dimension (episode detail only)"
    )
    nonfinite_steps: dict[str, list[int]] | None = Field(
        None, description="steps holding NaN/Inf per stream, first 100 (episode detail only)"
    )
    keep_range: list[float] | None = Field(
        None, description="[start, end) steps without the idle head and tail (detail only)"
    )

    @classmethod
    def of(
        cls,
        e: Episode,
        metrics: list[EpisodeMetric] | None = None,
        flags: list[FlagOut] | None = None,
        verdict: str | None = None,
    ) -> EpisodeOut:
        return cls(
            id=e.id,
            status=e.status,
            sha256=e.sha256,
            size_bytes=e.size_bytes,
            dataset=e.dataset,
            task=e.task,
            embodiment=e.embodiment,
            success=e.success,
            robot_id=e.robot_id,
            operator=e.operator,
            extra=e.extra or {},
            metadata_records=e.metadata_records or [],
            decoding=e.decoding,
            error=e.error,
            created_at=e.created_at,
            scored_at=e.scored_at,
            metrics={
                m.name: MetricOut(value=m.value, scorer=m.scorer, scorer_version=m.scorer_version)
                for m in metrics or []
            },
            flags=flags or [],
            verdict=verdict,
            links={"self": f"/episodes/{e.id}", "mcap": f"/episodes/{e.id}/mcap"},
        )


class UploadOut(EpisodeOut):
    duplicate: bool = Field(description="true when these bytes were uploaded before")


class EpisodePage(BaseModel):
    items: list[EpisodeOut]
    next_cursor: str | None = Field(description="pass as ?cursor= for the next page")


class StreamSeriesOut(BaseModel):
    topic: str
    names: list[str] = Field(default_factory=list, description="one per dimension")
    steps: int = Field(description="messages at full resolution")
    downsampled: bool = Field(description="true: each bucket's min and max per dimension")
    t: list[float] = Field(description="seconds from the stream's first message")
    values: list[list[float | None]] = Field(description="per dimension; null for NaN/Inf")
    nonfinite: list[float] = Field(description="times of steps holding NaN/Inf (first 200)")
    gaps: list[tuple[float, float]] = Field(description="clock gaps over 3x the median interval")
    hotspots: list[float] = Field(description="times where jerk exceeds the episode mean + 3σ")


class SeriesOut(BaseModel):
    episode_id: str
    streams: dict[str, StreamSeriesOut] = Field(description="by role: action, observation")
    missing: list[str] = Field(description="mapped roles whose topic holds no message")


class FieldSample(BaseModel):
    name: str
    sample: float | None = Field(description="the field's value in the topic's first message")


class TopicInfo(BaseModel):
    topic: str
    schema_name: str = Field(alias="schema", serialization_alias="schema")
    schema_encoding: str
    message_encoding: str
    messages: int
    start_ns: int | None
    duration_s: float
    rate_hz: float | None
    image: bool = Field(description="an image or video schema: a camera")
    rule: str | None = Field(description="how its messages become vectors")
    fields: list[FieldSample]
    skipped: list[str] = Field(description="clock fields left out")
    error: str | None = Field(description="why its messages do not decode")


class MetadataRecord(BaseModel):
    name: str
    metadata: dict[str, str]


class Suggestion(BaseModel):
    config: dict[str, Any] = Field(description="a body for PUT /datasets/{name}/config")
    camera_topics: list[str]
    reasons: list[str]


class InspectOut(BaseModel):
    topics: list[TopicInfo]
    metadata: list[MetadataRecord]
    suggested: Suggestion

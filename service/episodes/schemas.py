"""Response shapes of the episode API."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.api.params import TextIn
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
        "clock fields left out, notes on ambiguous dimensions and on joint states read by "
        "joint name",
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


class Difference(BaseModel):
    field: str
    stored: Any
    uploaded: Any


class UploadOut(EpisodeOut):
    duplicate: bool = Field(description="true when these bytes were uploaded before")
    differences: list[Difference] = Field(
        default_factory=list,
        description="for a duplicate: labels this upload gives that differ from the stored "
        "episode's (nothing is changed: PATCH /episodes/{id} does that)",
    )
    warnings: list[str] = Field(default_factory=list, description="the differences in words")


class BatchItemError(BaseModel):
    code: str
    message: str


class BatchItem(BaseModel):
    name: str = Field(description="the file's path in the archive")
    status: int = Field(
        description="202: stored now; 200: these bytes were stored before (`duplicate`); "
        "4xx: refused, `error` says why (the same codes POST /episodes answers)"
    )
    id: str | None = Field(None, description="the episode, when stored or known")
    sha256: str | None = None
    dataset: str | None = None
    duplicate: bool | None = None
    warnings: list[str] = Field(
        default_factory=list, description="for a duplicate: labels that differ, in words"
    )
    error: BatchItemError | None = None


class BatchOut(BaseModel):
    stored: int = Field(description="files stored as new episodes")
    duplicates: int = Field(description="files whose bytes were stored before")
    refused: int = Field(description="files refused (see each item's error)")
    items: list[BatchItem] = Field(description="one per file, in archive order")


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


class EpisodeChangeIn(TextIn):
    """Labels to change; a field left out stays as it is."""

    model_config = ConfigDict(extra="forbid")

    dataset: str | None = Field(None, min_length=1, max_length=200)
    task: str | None = Field(None, max_length=10_000)
    success: bool | None = Field(None, description="null: the outcome is unknown")
    embodiment: str | None = Field(None, max_length=200)
    robot_id: str | None = Field(None, max_length=200)
    operator: str | None = Field(None, max_length=200, description="null: no operator")

    @model_validator(mode="after")
    def _nulls(self) -> EpisodeChangeIn:
        for name in self.model_fields_set - NULLABLE - {"note"}:
            if getattr(self, name) is None:
                raise ValueError(f"{name} cannot be null; only success and operator can")
        return self

    def changes(self) -> dict[str, Any]:
        """The fields the request named, with their values (an explicit null included where
        the field allows one: success, operator)."""
        labels = self.model_fields_set & set(EpisodeChangeIn.model_fields)
        return {name: getattr(self, name) for name in sorted(labels)}


NULLABLE = frozenset({"success", "operator"})


class EpisodePatchIn(EpisodeChangeIn):
    note: str = Field("", max_length=4000, description="why: kept with the change")


class EditOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int = Field(description="the label revision this change made")
    episode_id: str
    dataset: str = Field(description="the episode's dataset after the change")
    field: str = Field(description="a label, or `deleted`")
    previous: Any
    value: Any
    note: str
    editor: str = Field(description="the API key id that made the change")
    editor_name: str = Field("", description="that key's name")
    created_at: dt.datetime


class EpisodeFilterIn(TextIn):
    """Which episodes a bulk operation touches; at least one criterion is required."""

    model_config = ConfigDict(extra="forbid")

    ids: list[str] | None = Field(None, max_length=10_000)
    dataset: list[str] | None = None
    status: list[str] | None = None
    embodiment: list[str] | None = None
    robot_id: list[str] | None = None
    task: str | None = None
    success: Literal["true", "false", "unknown"] | None = None
    flagged: bool | None = None
    reason: list[str] | None = Field(None, description="flag reasons; implies flagged")
    reviewed: bool | None = None


class BulkEditIn(TextIn):
    model_config = ConfigDict(extra="forbid")

    filter: EpisodeFilterIn
    set: EpisodeChangeIn
    note: str = Field("", max_length=4000)
    dry_run: bool = Field(False, description="answer what would change; change nothing")


class BulkReviewIn(TextIn):
    model_config = ConfigDict(extra="forbid")

    filter: EpisodeFilterIn
    verdict: Literal["keep", "drop"]
    note: str = Field("", max_length=4000)
    dry_run: bool = False


class BulkOut(BaseModel):
    matched: int = Field(description="episodes the filter selects")
    changed: int = Field(description="episodes changed (0 on a dry run)")
    episode_ids: list[str] = Field(description="the episodes that change (or would)")
    dry_run: bool


class DeleteOut(BaseModel):
    episode_id: str
    deleted: bool
    blob_removed: bool = Field(description="false when another episode still uses the bytes")
    edit: EditOut

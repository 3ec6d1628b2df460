"""Request and response shapes of the dataset API.

Response models forbid extra keys, so a field the pure cores add without a model to carry it
fails the tests instead of vanishing from the response.
"""

from __future__ import annotations

from collections import Counter
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    field_validator,
    model_serializer,
    model_validator,
)
from winnow_client.join import MAX_JOINED
from winnow_client.layout import MAX_NAMES

from service.api.params import no_nul
from service.datasets.repository import DEFAULT_ACTION_TOPIC, DEFAULT_OBSERVATION_TOPIC
from service.scoring.policy import Policy


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LabelRef(BaseModel):
    """Where a label is: a key of a Metadata record, or the last message of a topic that
    holds a value (a language instruction on std_msgs/String, a success on std_msgs/Bool)."""

    model_config = ConfigDict(extra="forbid")

    record: str | None = Field(
        None, min_length=1, max_length=200, description="a Metadata record's name"
    )
    key: str | None = Field(None, min_length=1, max_length=200, description="the key inside it")
    topic: str | None = Field(
        None,
        min_length=1,
        max_length=500,
        description="a topic whose last message holding a value gives the label (read when "
        "the episode is scored)",
    )
    field: str | None = Field(
        None,
        min_length=1,
        max_length=500,
        description="the field of the topic's messages; null: `data` (std_msgs), or the "
        "message's only field",
    )

    @model_serializer(mode="wrap")
    def _set_only(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # A record label has no topic and a topic label no record: shown without those nulls.
        return {k: v for k, v in handler(self).items() if v is not None}

    @model_validator(mode="after")
    def _one_place(self) -> LabelRef:
        if self.topic is not None:
            if self.record is not None or self.key is not None:
                raise ValueError("a label comes from a record (record, key) or a topic, not both")
        elif self.record is None or self.key is None:
            raise ValueError("a label needs `record` and `key`, or `topic` (and `field`)")
        elif self.field is not None:
            raise ValueError("`field` belongs to a topic label; a record label has `key`")
        return self


Label = Literal["task", "success", "embodiment", "robot_id", "operator"]
Name = Annotated[str, Field(min_length=1, max_length=200)]
DimensionNames = Annotated[list[Name], Field(min_length=1, max_length=MAX_NAMES)]
DroppedNames = Annotated[list[Name], Field(max_length=MAX_NAMES)]  # [] drops nothing


class TopicRef(BaseModel):
    model_config = ConfigDict(extra="forbid", from_attributes=True)

    topic: str = Field(min_length=1, max_length=500)
    field: str | None = Field(None, max_length=500, description="as action_field; null: the rule")
    fill: Literal["hold", "interpolate"] | None = Field(
        None,
        description="at each step: its latest message (hold), or interpolated in time between "
        "its messages; null: hold for actions, interpolate for observations",
    )


class DatasetConfigIn(BaseModel):
    """A typo must not silently become the default mapping: unknown keys are a 422."""

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        no_nul(data)  # topics, fields and names are stored as text: PostgreSQL refuses NUL
        if isinstance(data, dict):
            unknown = sorted(set(data) - set(cls.model_fields))
            if unknown:
                raise ValueError(
                    f"unknown key(s) {', '.join(unknown)}; known: {', '.join(cls.model_fields)}"
                )
        return data

    action_topic: str = Field(DEFAULT_ACTION_TOPIC, min_length=1, max_length=500)
    action_field: str | None = Field(
        None, max_length=500, description="dotted field path, e.g. `position`; null flattens"
    )
    observation_topic: str = Field(DEFAULT_OBSERVATION_TOPIC, min_length=1, max_length=500)
    observation_field: str | None = Field(None, max_length=500)
    labels: dict[Label, LabelRef] | None = Field(
        None,
        description="where the recorder writes labels the `episode` record does not hold, "
        'e.g. {"success": {"record": "final_metadata", "key": "success"}} or '
        '{"task": {"topic": "/instruction"}}; applied at upload (topics: when scored) and on '
        "rescore (query parameters still win)",
    )
    camera_topics: list[Annotated[str, Field(min_length=1, max_length=500)]] | None = Field(
        None,
        max_length=64,
        description="camera topics to score (docs/scoring.md, cameras); null scores every "
        "topic with an image schema, [] none",
    )

    action_names: DimensionNames | None = Field(
        None,
        description="the actions' dimension order (joint or field names): each episode is read "
        "in it by name, and one naming other dimensions is flagged dimension_mismatch. "
        "Pinned from the first episode scored under the mapping; null on a PUT keeps the "
        "pinned order where the action topic and field stay the same",
    )
    observation_names: DimensionNames | None = Field(
        None, description="the observations' dimension order, as action_names"
    )
    action_join: list[TopicRef] | None = Field(
        None,
        max_length=MAX_JOINED,
        description="topics joined onto the action topic's steps (a gripper's commands on a "
        "topic of their own, a second arm): each held at its latest message at each step, "
        "its dimensions after the action topic's (docs/scoring.md)",
    )
    observation_join: list[TopicRef] | None = Field(
        None, max_length=MAX_JOINED, description="topics joined onto the observation topic's"
    )

    action_drop: DroppedNames | None = Field(
        None,
        description="action dimensions left out of every episode, by name (a joint that never "
        "has a reading, a constant effort); a name an episode lacks is ignored",
    )
    observation_drop: DroppedNames | None = Field(
        None, description="observation dimensions left out, as action_drop"
    )

    action_clock: str | None = Field(
        None,
        min_length=1,
        max_length=200,
        description="the actions' clock: null or `log_time` (when the recorder logged each "
        "message), `publish_time`, or a field path to a time in the message (`header.stamp`: "
        "when the publisher stamped it, free of the network's bursts)",
    )
    observation_clock: str | None = Field(
        None, min_length=1, max_length=200, description="the observations' clock, as action_clock"
    )

    @model_validator(mode="after")
    def _joins_differ(self) -> DatasetConfigIn:
        for role in ("action", "observation"):
            main = (getattr(self, f"{role}_topic"), getattr(self, f"{role}_field") or None)
            seen = {main}
            for j in getattr(self, f"{role}_join") or []:
                key = (j.topic, j.field or None)
                if key in seen:
                    raise ValueError(
                        f"{role}_join lists {j.topic!r} (field {j.field!r}) twice, or the "
                        f"{role} topic itself"
                    )
                seen.add(key)
        return self

    @field_validator("action_names", "observation_names", "action_drop", "observation_drop")
    @classmethod
    def _distinct(cls, names: list[str] | None) -> list[str] | None:
        if names is not None:
            twice = sorted(n for n, k in Counter(names).items() if k > 1)
            if twice:
                raise ValueError(f"names must be distinct; listed more than once: {twice[:6]}")
        return names


class DatasetConfigOut(DatasetConfigIn):
    model_config = ConfigDict(from_attributes=True)  # DatasetConfigOut.model_validate(row)

    name: str
    check: ConfigCheck | None = Field(
        None,
        description="PUT only: what the dataset's most recent stored episodes decode to under "
        "this mapping (with ?dry_run=true nothing is changed)",
    )


class PolicyOut(BaseModel):
    dataset: str
    version: int
    policy: Policy
    rescore_jobs: int = Field(0, description="scoring jobs queued by this change")


class DatasetSummary(BaseModel):
    name: str
    episodes: int
    by_status: dict[str, int]
    policy_version: int


class RescoreOut(BaseModel):
    dataset: str
    jobs: int


class DimNormalization(Strict):
    name: str
    mean: float | None
    std: float | None
    min: float | None
    max: float | None
    q01: float | None
    q99: float | None


class NormalizationOut(Strict):
    dataset: str | None = None
    episodes: int
    steps: int | None = None
    quantile_sample_rows: int | None = None
    dims: int
    per_dim: list[DimNormalization]
    note: str | None = Field(None, description="why there are no statistics, when there are none")


class DimCompare(Strict):
    dim: int
    wasserstein: float | None
    ks: float
    mean_shift_sigma: float | None
    std_ratio: float | None
    range_overlap: float | None


class CompareOut(Strict):
    a: str
    b: str
    dims: dict[str, int] = Field(description="action dimensions of a and b, and compared")
    sample_rows: dict[str, int]
    per_dim: list[DimCompare]
    negative_transfer_risk: bool
    warnings: list[str]


class LengthStats(Strict):
    mean: float
    std: float
    min: float
    max: float
    cv: float | None


class ReportDim(Strict):
    dim: int
    name: str
    mean: float | None
    std: float | None
    min: float | None
    max: float | None
    utilisation: float | None


class ReportActions(Strict):
    dims: int
    utilisation_basis: str
    episodes: int = Field(description="the baseline episodes the statistics are over")
    per_dim: list[ReportDim]


class JerkStats(Strict):
    mean: float | None
    max: float | None
    above_mean_plus_2sigma: int = Field(description="the jerk_outlier rule's count")


class Diversity(Strict):
    mean: float | None
    std: float | None
    clusters: int | None
    silhouette: float | None
    sample_size: int
    population: int


class Histogram(Strict):
    edges: list[float]
    counts: list[int]
    mean: float
    std: float
    sigmas: float
    lower: float
    upper: float


class Check(Strict):
    status: Literal["pass", "warn", "unknown"]
    value: float | None
    rule: str


class SuccessStats(Strict):
    rate: float | None
    known: int
    coverage: float | None


class RelativeStats(Strict):
    baseline_episodes: int
    length_outliers: int
    length_judged_by: str = Field(
        description="what the length rule measured: `duration` (how long each episode's "
        "clock ran), or `steps` where some baseline episode has no clock that ran"
    )
    small_task_episodes: int = Field(
        description="baseline episodes not judged by the length and jerk rules: their task "
        "has too few episodes (5 or fewer) to judge by, and the dataset's other tasks are "
        "judged among their own"
    )
    jerk_outliers: int


class ReportOut(Strict):
    dataset: str
    episodes: int
    scored: int
    failed: int
    flagged: int
    relative: RelativeStats
    success: SuccessStats
    length: LengthStats | None
    total_transitions: int
    actions: ReportActions
    jerk: JerkStats | None
    diversity: Diversity
    histograms: dict[str, Histogram | None]
    checks: dict[str, Check]


class EpisodeDecodes(BaseModel):
    episode_id: str
    ok: bool
    error: str | None = Field(description="why it does not decode under the mapping")
    missing: list[str] = Field(description="mapped roles whose topic holds no message")
    dims: dict[str, int] = Field(description="per role, the vector width")
    names: dict[str, list[str]] = Field(description="per role, the dimension names")
    topics: list[str] = Field(description="the topics the file has")
    mismatched: dict[str, str] = Field(
        default_factory=dict,
        description="per role, why its dimensions do not fit the dataset's order (it would "
        "be flagged dimension_mismatch)",
    )
    labels: dict[str, str | None] = Field(
        default_factory=dict,
        description="per label mapped to a topic, what the topic gives (null: nothing; "
        "`label_notes` says why)",
    )
    label_notes: list[str] = Field(default_factory=list)


class ConfigCheck(BaseModel):
    checked: int = Field(description="stored episodes decoded (the most recent ones)")
    decodes: int = Field(description="of them, those that decode with a mapped stream present")
    episodes: list[EpisodeDecodes]
    applied: bool = Field(description="false for ?dry_run=true: nothing was changed")


DatasetConfigOut.model_rebuild()

"""Typed shapes of the server's answers. `tests/test_client_contract.py` checks each against the
server's OpenAPI schema, so a change on either side fails until the other follows."""

from __future__ import annotations

from typing import Any, TypedDict

# The episode labels of the MCAP convention (the `episode` Metadata record's keys), which
# uploads may also give as query parameters or tus Upload-Metadata. The server uses this too.
EPISODE_FIELDS = ("dataset", "task", "embodiment", "success", "robot_id", "operator")


class Metric(TypedDict):
    value: float | None
    scorer: str
    scorer_version: str


class Flag(TypedDict):
    reason: str
    value: float | None
    threshold: float | None
    detail: str
    scorer_version: str
    relative: bool


class ActionDim(TypedDict):
    dim: int
    name: str
    min: float | None
    max: float | None
    mean: float | None
    std: float | None
    utilisation: float | None


class Episode(TypedDict):
    id: str
    status: str
    sha256: str
    size_bytes: int
    dataset: str
    task: str
    embodiment: str
    success: bool | None
    robot_id: str
    operator: str | None
    extra: dict[str, Any]
    metadata_records: list[dict[str, Any]]
    decoding: dict[str, Any] | None
    error: str | None
    created_at: str
    scored_at: str | None
    metrics: dict[str, Metric]
    flags: list[Flag]
    verdict: str | None
    links: dict[str, str]
    actions: list[ActionDim] | None
    nonfinite_steps: dict[str, list[int]] | None
    keep_range: list[float] | None


class Difference(TypedDict):
    field: str
    stored: Any
    uploaded: Any


class Upload(Episode):
    duplicate: bool
    differences: list[Difference]  # a duplicate's labels that differ from the stored ones
    warnings: list[str]


class BatchItem(TypedDict, total=False):
    name: str  # the file's path in the archive
    status: int  # 202 stored now, 200 stored before (duplicate), 4xx refused (see error)
    id: str | None
    sha256: str | None
    dataset: str | None
    duplicate: bool | None
    warnings: list[str]
    error: dict[str, str] | None  # {"code": ..., "message": ...}


class BatchResult(TypedDict):
    stored: int
    duplicates: int
    refused: int
    items: list[BatchItem]  # one per file, in the order sent


class Edit(TypedDict):
    id: int  # the label revision
    episode_id: str
    dataset: str
    field: str  # a label, or "deleted"
    previous: Any
    value: Any
    note: str
    editor: str
    editor_name: str
    created_at: str


class BulkResult(TypedDict):
    matched: int
    changed: int
    episode_ids: list[str]
    dry_run: bool


class EpisodePage(TypedDict):
    items: list[Episode]
    next_cursor: str | None


class Review(TypedDict):
    id: int
    episode_id: str
    verdict: str
    previous: str | None
    note: str
    reviewer: str
    reviewer_name: str
    created_at: str


class WhoAmI(TypedDict):
    id: str
    name: str
    role: str
    permissions: list[str]


class DatasetSummary(TypedDict):
    name: str
    episodes: int
    by_status: dict[str, int]
    policy_version: int


# The server schema each model mirrors (for the contract test).
SCHEMAS: dict[str, type] = {
    "MetricOut": Metric,
    "FlagOut": Flag,
    "ActionDimOut": ActionDim,
    "EpisodeOut": Episode,
    "UploadOut": Upload,
    "Difference": Difference,
    "EditOut": Edit,
    "BulkOut": BulkResult,
    "BatchOut": BatchResult,
    "BatchItem": BatchItem,
    "EpisodePage": EpisodePage,
    "ReviewOut": Review,
    "WhoAmIOut": WhoAmI,
    "DatasetSummary": DatasetSummary,
}

"""Episode metadata: labels from the file's Metadata records, merged with upload overrides.

Precedence, per label: a query parameter (or tus Upload-Metadata) given with the upload, then
the record and key the dataset's config names for it (`labels`, for recorders that write
their own records, e.g. `final_metadata.success = "True"`), then the convention's `episode`
record, then a rosbag2 bag's custom data (`rosbag2_custom_data`, for the convention's
keys). Where each label came from is kept in the episode's `extra.label_sources`, so a
rescore can re-derive the file-based ones after the config changes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from winnow_client.models import EPISODE_FIELDS
from winnow_client.rosbag2 import CUSTOM_DATA_RECORD

from service.errors import Unprocessable

KNOWN = EPISODE_FIELDS  # the convention's keys, shared with the client
LABELS = ("task", "success", "embodiment", "robot_id", "operator")  # a config may map these
QUERY = "query"  # label source: given with the upload
EDIT = "edit"  # label source: set by PATCH /episodes/{id} or a bulk edit
EPISODE_RECORD = "episode"
# Recorders and operators' tools write outcomes in words too ("succeeded", "failure").
_TRUE = {"true", "1", "yes", "y", "t", "success", "succeeded", "successful", "pass", "passed", "ok"}
_FALSE = {"false", "0", "no", "n", "f", "failure", "failed", "fail"}
_MAX_NAME = 200


@dataclass(frozen=True)
class EpisodeMeta:
    dataset: str
    task: str = ""
    embodiment: str = ""
    success: bool | None = None
    robot_id: str = ""
    operator: str | None = None
    extra: dict[str, str] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)  # label -> query | record.key
    notes: list[str] = field(default_factory=list)


def parse_success(value: str | None) -> bool | None:
    """Missing or empty success is *unknown*, never assumed true."""
    if value is None or value.strip() == "":
        return None
    v = value.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise Unprocessable(f"success must be true or false, got {value!r}")


Records = Sequence[Mapping[str, Any]]  # [{"name": ..., "metadata": {key: value}}]


def _record(records: Records, name: str) -> Mapping[str, str] | None:
    for r in records:
        if r.get("name") == name and isinstance(r.get("metadata"), Mapping):
            return r["metadata"]  # type: ignore[no-any-return]
    return None


TopicValues = Mapping[str, tuple[str | None, str]]  # label -> (value, "topic:/x.data")


def mapped_labels(
    records: Records,
    labels: Mapping[str, Mapping[str, str]] | None,
    topics: TopicValues | None = None,
) -> tuple[dict[str, str], dict[str, str]]:
    """(label -> value, label -> "record.key" or "topic:/t.field") for the labels a dataset
    config maps. A label mapped to a topic is only known once a worker has read the file
    (`topics`, from decoding); at upload it is not set here."""
    values: dict[str, str] = {}
    sources: dict[str, str] = {}
    for label, where in (labels or {}).items():
        if "topic" in where:
            value, source = (topics or {}).get(label, (None, ""))
            if value is not None:
                values[label], sources[label] = value, source
            continue
        rec = _record(records, where.get("record", ""))
        key = where.get("key", "")
        if rec is not None and key in rec:
            values[label] = rec[key]
            sources[label] = f"{where['record']}.{key}"
    return values, sources


def merge(
    from_file: Mapping[str, str] | None,
    overrides: Mapping[str, str | None],
    *,
    records: Records = (),
    labels: Mapping[str, Mapping[str, str]] | None = None,
    topics: TopicValues | None = None,
) -> EpisodeMeta:
    # A rosbag2 bag's --custom-data (written into the file by the client, rosbag2.py), for
    # the convention's keys, below the convention's own record.
    custom = {k: v for k, v in (_record(records, CUSTOM_DATA_RECORD) or {}).items() if k in KNOWN}
    values = {**custom, **(from_file or {})}
    sources = {k: f"{CUSTOM_DATA_RECORD}.{k}" for k in custom if k in LABELS}
    sources.update({k: EPISODE_RECORD for k in from_file or {} if k in LABELS})
    mapped, mapped_from = mapped_labels(records, labels, topics)
    values.update(mapped)
    sources.update(mapped_from)
    given = {k: v for k, v in overrides.items() if v is not None}
    values.update(given)
    sources.update({k: QUERY for k in given if k in LABELS})
    notes: list[str] = []
    if sources.get("success") not in (None, QUERY, EPISODE_RECORD):
        try:
            parse_success(values.get("success"))
        except Unprocessable:
            # A recorder's own value that reads as neither: unknown, and the episode says so.
            notes.append(
                f"success from {sources['success']} is {values['success']!r}: "
                "neither true nor false, so unknown"
            )
            values["success"] = ""
    dataset = (values.get("dataset") or "").strip()
    if not dataset:
        raise Unprocessable(
            "dataset is required: put it in the MCAP 'episode' Metadata record or pass "
            "?dataset=... (see docs/mcap-convention.md)"
        )
    for name in ("dataset", "embodiment", "robot_id", "operator"):
        if len(values.get(name) or "") > _MAX_NAME:
            raise Unprocessable(f"{name} is longer than {_MAX_NAME} characters")
    return EpisodeMeta(
        dataset=dataset,
        task=values.get("task", ""),
        embodiment=values.get("embodiment", ""),
        success=parse_success(values.get("success")),
        robot_id=values.get("robot_id", ""),
        operator=values.get("operator") or None,
        extra={k: v for k, v in values.items() if k not in KNOWN},
        sources=sources,
        notes=notes,
    )


def check_overrides(overrides: Mapping[str, str | None]) -> None:
    """The labels given with a request, checked before any file is read (a batch applies
    them to every file, so they are refused once, not file by file)."""
    parse_success(overrides.get("success"))
    for name in ("dataset", "embodiment", "robot_id", "operator"):
        if len(overrides.get(name) or "") > _MAX_NAME:
            raise Unprocessable(f"{name} is longer than {_MAX_NAME} characters")


def rederive(
    records: Records,
    dataset: str,
    current: Mapping[str, str | None],
    sources: Mapping[str, str],
    labels: Mapping[str, Mapping[str, str]] | None,
    topics: TopicValues | None = None,
) -> EpisodeMeta:
    """The labels a stored episode's records (and, read by a worker, its label topics) give
    under the dataset's config now; labels that were given with the upload or edited since
    (source `query`, `edit`) stay as they are."""
    kept = {k: current.get(k) for k, src in sources.items() if src in (QUERY, EDIT)}
    meta = merge(
        _record(records, EPISODE_RECORD),
        {**kept, "dataset": dataset},
        records=records,
        labels=labels,
        topics=topics,
    )
    edited = {k: EDIT for k, src in sources.items() if src == EDIT}
    return dataclasses.replace(meta, sources={**meta.sources, **edited}) if edited else meta

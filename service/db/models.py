"""All ORM tables live here; the queries live in their domain's repository module.

Keeping the tables in one module avoids import cycles from cross-domain foreign keys.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    SmallInteger,
    String,
    Text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from service.db.types import UTCDateTime, utcnow

# Stable constraint names, so migrations are identical on every backend.
NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON, list[str]: JSON, list[Any]: JSON}


class ApiKey(Base):
    __tablename__ = "api_keys"

    id: Mapped[str] = mapped_column(String(16), primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    role: Mapped[str] = mapped_column(String(16))
    secret_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)


class Episode(Base):
    __tablename__ = "episodes"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    dataset: Mapped[str] = mapped_column(String(200))
    task: Mapped[str] = mapped_column(Text, default="")
    embodiment: Mapped[str] = mapped_column(String(200), default="")
    success: Mapped[bool | None] = mapped_column(Boolean, nullable=True)
    robot_id: Mapped[str] = mapped_column(String(200), default="")
    operator: Mapped[str | None] = mapped_column(String(200), nullable=True)
    extra: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    status: Mapped[str] = mapped_column(String(16), default="queued")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    uploaded_by: Mapped[str | None] = mapped_column(String(16), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    scored_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # The eligibility generation of the last write that touched what a mix reads of this
    # episode (service/db/generation.py): the mixing index re-reads only rows above its own.
    change_seq: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")
    # Cameras the last scoring found (None: scored before they were counted): the relative
    # camera_missing rule reads it with the row, not through a metrics join.
    cameras: Mapped[int | None] = mapped_column(SmallInteger, nullable=True)
    # The `length` and `jerk_per_s3` metrics of the last scoring, copied here (migration 0022)
    # so the mixing index loads from this one table: its relative rules judge them.
    length: Mapped[float | None] = mapped_column(Float, nullable=True)
    jerk: Mapped[float | None] = mapped_column(Float, nullable=True)
    # Its `duration_s` (migration 0026): what the length rule judges where every baseline
    # episode has a clock.
    duration: Mapped[float | None] = mapped_column(Float, nullable=True)
    # How the last scoring decoded it (per role: topic, field, rule, dimension names, skipped
    # clock fields, notes), and every Metadata record of the file as [{name, metadata}].
    decoding: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    metadata_records: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)

    __table_args__ = (
        Index("ix_episodes_dataset_id", "dataset", "id"),
        Index("ix_episodes_status_id", "status", "id"),
        Index("ix_episodes_change_seq", "change_seq"),
        # PostgreSQL also has ix_episodes_change_stripe on (change_seq % 16, change_seq),
        # made by migration 0023 alone: an expression index SQLite has no use for.
        Index("ix_episodes_dataset_scored_at", "dataset", "scored_at", "id"),
    )


class EpisodeMetric(Base):
    __tablename__ = "episode_metrics"

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), primary_key=True
    )
    name: Mapped[str] = mapped_column(String(100), primary_key=True)
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    scorer: Mapped[str] = mapped_column(String(100))
    scorer_version: Mapped[str] = mapped_column(String(32))
    # Copied from the episode (which never changes dataset): dataset statistics read one
    # index range instead of joining 10^5 episodes.
    dataset: Mapped[str] = mapped_column(String(200), default="")

    # Covering (value, episode_id included): a dataset's lengths are one index-only scan.
    __table_args__ = (
        Index("ix_episode_metrics_dataset_name", "dataset", "name", "value", "episode_id"),
    )


class EpisodeFlag(Base):
    __tablename__ = "episode_flags"

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), primary_key=True
    )
    reason: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[float | None] = mapped_column(Float, nullable=True)
    threshold: Mapped[float | None] = mapped_column(Float, nullable=True)
    detail: Mapped[str] = mapped_column(Text, default="")
    scorer: Mapped[str] = mapped_column(String(100))
    scorer_version: Mapped[str] = mapped_column(String(32))

    __table_args__ = (Index("ix_episode_flags_reason", "reason"),)


class EpisodeVector(Base):
    """Per-episode arrays (per-dimension stats, fingerprint, a bounded action sample).

    Stored as little-endian float64 bytes: a dataset report reads 10^5 of them, and
    `np.frombuffer` over the joined bytes is orders of magnitude faster than parsing JSON.
    """

    __tablename__ = "episode_vectors"

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), primary_key=True
    )
    name: Mapped[str] = mapped_column(String(100), primary_key=True)
    data: Mapped[bytes] = mapped_column(LargeBinary)
    scorer: Mapped[str] = mapped_column(String(100))
    dataset: Mapped[str] = mapped_column(String(200), default="")

    __table_args__ = (Index("ix_episode_vectors_dataset_name", "dataset", "name", "episode_id"),)


class Job(Base):
    __tablename__ = "jobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    # None for a job about no one episode (kind learn_weights); its input is `payload`.
    episode_id: Mapped[str | None] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), nullable=True
    )
    kind: Mapped[str] = mapped_column(String(32), default="score")
    payload: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    state: Mapped[str] = mapped_column(String(16), default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    run_after: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    lease_expires_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    worker: Mapped[str | None] = mapped_column(String(100), nullable=True)
    last_error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    duration_s: Mapped[float | None] = mapped_column(Float, nullable=True)

    __table_args__ = (
        Index("ix_jobs_state_run_after", "state", "run_after"),
        Index("ix_jobs_episode_id", "episode_id"),
    )


class IdempotencyRecord(Base):
    __tablename__ = "idempotency_keys"

    api_key_id: Mapped[str] = mapped_column(String(16), primary_key=True)
    key: Mapped[str] = mapped_column(String(200), primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64))
    episode_id: Mapped[str] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class DatasetConfig(Base):
    __tablename__ = "dataset_configs"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    action_topic: Mapped[str] = mapped_column(String(500), default="/action")
    action_field: Mapped[str | None] = mapped_column(String(500), nullable=True)
    observation_topic: Mapped[str] = mapped_column(String(500), default="/observation/state")
    observation_field: Mapped[str | None] = mapped_column(String(500), nullable=True)
    policy: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    policy_version: Mapped[int] = mapped_column(Integer, default=1)
    # Where the recorder writes labels: {label: {"record": name, "key": key}} (docs/scoring.md).
    labels: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # Camera topics to score: None for every topic with an image schema, [] for none.
    camera_topics: Mapped[list[str] | None] = mapped_column(JSON, nullable=True)
    # Per role, the dataset's dimension order (winnow_client.layout): set in the config, or
    # pinned by the worker from the first episode it scores under the mapping.
    action_names: Mapped[list[str] | None] = mapped_column(JSON, nullable=True)
    observation_names: Mapped[list[str] | None] = mapped_column(JSON, nullable=True)
    # Per role, topics joined onto its main topic's steps: [{"topic": ..., "field": ...}]
    # (winnow_client.join); None or [] for none.
    action_join: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    observation_join: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    # Per role, dimension names left out of every episode (a joint that never has a reading).
    action_drop: Mapped[list[str] | None] = mapped_column(JSON, nullable=True)
    observation_drop: Mapped[list[str] | None] = mapped_column(JSON, nullable=True)
    # Per role, the steps' clock: None for log time, "publish_time", or a field path to a time.
    action_clock: Mapped[str | None] = mapped_column(String(200), nullable=True)
    observation_clock: Mapped[str | None] = mapped_column(String(200), nullable=True)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class Mix(Base):
    """A stored manifest: the exact bytes served, so a re-fetch is byte-identical forever."""

    __tablename__ = "mixes"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    n: Mapped[int] = mapped_column(Integer)
    body: Mapped[bytes] = mapped_column(LargeBinary)  # zstd-compressed JSON
    created_by: Mapped[str | None] = mapped_column(String(16), nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    # The newest episode edit when it was stored: edits and deletions after it are what a
    # fetch reports as changed since (service/episodes/audit.py).
    edit_seq: Mapped[int] = mapped_column(BigInteger, default=0, server_default="0")


class WeightSet(Base):
    """Stored mixture weights over groups (datasets, tasks, robots, ...). Versions are never
    changed: a PUT adds one, and a manifest names the version it used."""

    __tablename__ = "weight_sets"

    name: Mapped[str] = mapped_column(String(200), primary_key=True)
    version: Mapped[int] = mapped_column(Integer, primary_key=True)
    group_by: Mapped[str] = mapped_column(String(200))
    weights: Mapped[dict[str, Any]] = mapped_column(JSON)
    source: Mapped[str] = mapped_column(Text, default="")
    notes: Mapped[str] = mapped_column(Text, default="")
    # How a learned set was made (steps, seed, per-group losses), for sets the learner wrote.
    provenance: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_by: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class EpisodeSignature(Base):
    """An episode's near-duplicate signature (service/scoring/signature.py), one row: the
    trajectory hash as four 16-bit bands, each indexed, so the episodes sharing a band are
    found by equality lookups, never by a scan; the frame hash, the step count and the
    actions' levels beside."""

    __tablename__ = "episode_signatures"

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), primary_key=True
    )
    steps: Mapped[int] = mapped_column(Integer)
    t0: Mapped[int] = mapped_column(Integer, index=True)
    t1: Mapped[int] = mapped_column(Integer, index=True)
    t2: Mapped[int] = mapped_column(Integer, index=True)
    t3: Mapped[int] = mapped_column(Integer, index=True)
    f0: Mapped[int | None] = mapped_column(Integer, nullable=True)
    f1: Mapped[int | None] = mapped_column(Integer, nullable=True)
    f2: Mapped[int | None] = mapped_column(Integer, nullable=True)
    f3: Mapped[int | None] = mapped_column(Integer, nullable=True)
    # Each action dimension's mean then spread, float64 LE; NULL for older signatures.
    levels: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)


class FrameThumbnail(Base):
    """A camera frame served as a thumbnail (`GET /episodes/{id}/frames`), kept in the blob
    store by its own hash: the request's time to a tenth of a second and the width name it."""

    __tablename__ = "frame_thumbnails"

    episode_id: Mapped[str] = mapped_column(
        ForeignKey("episodes.id", ondelete="CASCADE"), primary_key=True
    )
    topic: Mapped[str] = mapped_column(String(500), primary_key=True)
    tenth: Mapped[int] = mapped_column(BigInteger, primary_key=True)  # requested t, 0.1 s
    width: Mapped[int] = mapped_column(Integer, primary_key=True)
    frame_ns: Mapped[int] = mapped_column(BigInteger)  # the frame's log time
    sha256: Mapped[str] = mapped_column(String(64))

    __table_args__ = (Index("ix_frame_thumbnails_sha256", "sha256"),)


class Export(Base):
    """A stored manifest written as a training dataset (LeRobot, robomimic HDF5): a job of the
    queue whose result, a tar, lives in the blob store. The id is a content address of the
    manifest and the options, so asking again returns the same export and the same bytes."""

    __tablename__ = "exports"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    mix_id: Mapped[str] = mapped_column(ForeignKey("mixes.id", ondelete="CASCADE"))
    format: Mapped[str] = mapped_column(String(32))
    options: Mapped[dict[str, Any]] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(16), default="queued")
    job_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    done: Mapped[int] = mapped_column(Integer, default=0)
    total: Mapped[int] = mapped_column(Integer, default=0)
    sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    size_bytes: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    report: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_by: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)

    __table_args__ = (Index("ix_exports_mix_id", "mix_id"),)


class Counter(Base):
    """Change counters; `eligibility` moves whenever what a mix may draw from can change."""

    __tablename__ = "counters"

    name: Mapped[str] = mapped_column(String(50), primary_key=True)
    value: Mapped[int] = mapped_column(BigInteger, default=0)


class Tally(Base):
    """Folded totals of what the triggers of migration 0020 append to `tally_deltas`:
    `jobs:<state>`, `episodes:<status>`, `stored_bytes`, `scoring:le:<bucket>`, `scoring:sum`
    (service/observability/tallies.py)."""

    __tablename__ = "tallies"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[float] = mapped_column(Float)


class TallyDelta(Base):
    """One change to a tally, appended by a trigger in the writer's own transaction."""

    __tablename__ = "tally_deltas"

    id: Mapped[int] = mapped_column(
        BigInteger().with_variant(Integer, "sqlite"), primary_key=True, autoincrement=True
    )
    name: Mapped[str] = mapped_column(String(64))
    value: Mapped[float] = mapped_column(Float)


class Review(Base):
    """A curator's verdict on an episode. Rows are never updated: the history is the audit
    trail, and the latest row is the episode's verdict."""

    __tablename__ = "reviews"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    episode_id: Mapped[str] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"))
    dataset: Mapped[str] = mapped_column(String(200))
    verdict: Mapped[str] = mapped_column(String(8))
    previous: Mapped[str | None] = mapped_column(String(8), nullable=True)
    note: Mapped[str] = mapped_column(Text, default="")
    reviewer: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)

    __table_args__ = (
        Index("ix_reviews_episode_id_id", "episode_id", "id"),
        Index("ix_reviews_dataset_id", "dataset", "id"),
    )


class EpisodeEdit(Base):
    """One change of an episode's labels, or its deletion. Rows are never updated or removed
    (no foreign key: the record of a deletion outlives the episode); the id orders them, and
    it is the label revision a manifest records.

    `dataset` is the episode's dataset after the change (for a deletion, the one it was in);
    a move's `previous` is the dataset it left. `change_seq` is the eligibility generation of
    the change, so the mixing index drops the rows an episode left (service/mixing/index.py).
    """

    __tablename__ = "episode_edits"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    episode_id: Mapped[str] = mapped_column(String(32))
    dataset: Mapped[str] = mapped_column(String(200))
    field: Mapped[str] = mapped_column(String(32))  # a label, or "deleted"
    previous: Mapped[Any] = mapped_column(JSON, nullable=True)
    value: Mapped[Any] = mapped_column(JSON, nullable=True)
    note: Mapped[str] = mapped_column(Text, default="")
    editor: Mapped[str] = mapped_column(String(16))
    change_seq: Mapped[int] = mapped_column(BigInteger, default=0)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)

    __table_args__ = (
        Index("ix_episode_edits_episode_id_id", "episode_id", "id"),
        Index("ix_episode_edits_dataset_id", "dataset", "id"),
        Index("ix_episode_edits_change_seq", "change_seq"),
    )


class SpotCheck(Base):
    """A reproducible uniform sample of a dataset's scored episodes for manual review."""

    __tablename__ = "spot_checks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    dataset: Mapped[str] = mapped_column(String(200))
    fraction: Mapped[float] = mapped_column(Float)
    seed: Mapped[int] = mapped_column(Integer)
    episode_ids: Mapped[list[str]] = mapped_column(JSON)
    created_by: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class Event(Base):
    """Episode changes for `GET /events` (server-sent events, resumable by id)."""

    __tablename__ = "events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(String(32))
    episode_id: Mapped[str] = mapped_column(String(32))
    dataset: Mapped[str] = mapped_column(String(200))
    data: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)

    __table_args__ = (Index("ix_events_created_at", "created_at"),)


class ResumableUpload(Base):
    """A tus upload in progress (`/uploads`). `received` (the Upload-Offset) counts only bytes
    already fsynced, so a HEAD after any crash reports no more than is durably stored."""

    __tablename__ = "resumable_uploads"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    api_key_id: Mapped[str] = mapped_column(String(16))
    length: Mapped[int] = mapped_column(BigInteger)
    received: Mapped[int] = mapped_column(BigInteger, default=0)  # the tus Upload-Offset
    meta: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime)
    episode_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)

    __table_args__ = (Index("ix_resumable_uploads_expires_at", "expires_at"),)

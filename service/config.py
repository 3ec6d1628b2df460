"""Settings: every knob is a `WINNOW_*` environment variable, validated once at start.

Nothing reads the environment at import time; `Settings.from_env()` is called by the CLI (or a
test builds `Settings(...)` directly) and the object is passed down explicitly.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

ENV_PREFIX = "WINNOW_"


class Settings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    data_dir: Path = Field(Path("data"), description="Local state: SQLite file, blobs, temp files.")
    database_url: str = Field(
        "", description="SQLAlchemy URL; default `sqlite:///<data_dir>/winnow.db`."
    )
    blob_url: str = Field(
        "",
        description="Blob store: `file:///abs/path` or `s3://bucket/prefix` (endpoint and "
        "credentials from the AWS variables); default `file://<data_dir>/blobs`.",
    )
    db_pool_size: int = Field(
        5, ge=1, description="PostgreSQL: connections each process keeps open."
    )
    db_max_overflow: int = Field(
        10, ge=0, description="PostgreSQL: extra connections a process may open under load."
    )
    upload_expire_seconds: int = Field(
        86400, ge=60, description="A resumable (tus) upload expires this long after its last write."
    )
    event_retention_seconds: int = Field(
        7 * 86400,
        ge=60,
        description="Events older than this are removed (GET /events cannot resume before).",
    )
    event_retention_count: int = Field(
        1_000_000, ge=10, description="At most this many of the newest events are kept."
    )
    rate_limit_per_second: float = Field(
        50.0,
        ge=0,
        description="Requests a second each non-admin API key may make, per API process "
        "(0: unlimited); over it: 429 with Retry-After.",
    )
    rate_limit_burst: int = Field(200, ge=1, description="Requests a key may make at once.")
    max_json_bytes: int = Field(
        1 * 2**20, gt=0, description="Largest request body on routes other than uploads."
    )
    cors_origins: str = Field(
        "",
        description="Comma-separated browser origins allowed to call the API; empty: none "
        "(CORS closed; the UI at /ui is same-origin).",
    )
    presign_seconds: int = Field(
        3600, ge=60, le=7 * 86400, description="Lifetime of presigned S3 download URLs."
    )
    host: str = Field("127.0.0.1", description="Address the API binds to.")
    port: int = Field(8000, ge=0, le=65535, description="Port the API binds to.")
    workers: int = Field(
        default_factory=lambda: os.cpu_count() or 1,
        ge=0,
        description="Quality-worker processes `winnow serve` starts (default: CPU count).",
    )
    max_upload_bytes: int = Field(
        8 * 2**30, gt=0, description="Largest accepted episode upload (bytes); larger gets 413."
    )
    max_chunk_bytes: int = Field(
        256 * 2**20,
        gt=0,
        description="Most bytes one MCAP chunk may decompress to, whatever it declares.",
    )
    max_record_bytes: int = Field(
        512 * 2**20, gt=0, description="Largest single MCAP record the decoder will load."
    )
    max_metadata_bytes: int = Field(
        1 * 2**20, gt=0, description="Largest MCAP Metadata record accepted at upload."
    )
    lease_seconds: float = Field(
        30.0, gt=0, description="Job lease; a worker renews it every third of this."
    )
    job_timeout_seconds: float = Field(
        600.0, gt=0, description="A scoring job running longer is stopped and its episode failed."
    )
    export_timeout_seconds: float = Field(
        3600.0, gt=0, description="An export job running longer is stopped and failed."
    )
    max_attempts: int = Field(3, ge=1, description="Scoring attempts before a job is failed.")
    poll_seconds: float = Field(0.5, gt=0, description="Idle worker poll interval.")
    # 64: with a backlog of standard episodes a worker's per-batch cost (a claim's and a
    # finish's commits) was ~12 % of its CPU at 16 (bench/ingest_rate.py); BATCH_SECONDS caps
    # a batch of slower episodes below it.
    claim_batch: int = Field(
        64,
        ge=1,
        le=500,
        description="Most scoring jobs a worker claims and commits together (fewer when "
        "its jobs are slow).",
    )
    scorers: str = Field(
        "",
        description="Extra scorers, comma-separated `module:attribute`, beside the "
        "`winnow.scorers` entry points.",
    )
    bootstrap_admin_key: str | None = Field(
        None, description="When set at start, this admin key is registered (idempotent)."
    )
    log_level: str = Field("info", description="Python log level name.")

    @field_validator("bootstrap_admin_key")
    @classmethod
    def _key_shape(cls, v: str | None) -> str | None:
        if v is not None and len(v) < 16:
            raise ValueError("must be at least 16 characters")
        return v or None

    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{(self.data_dir / 'winnow.db').resolve()}"

    @property
    def resolved_blob_url(self) -> str:
        return self.blob_url or f"file://{(self.data_dir / 'blobs').resolve()}"

    @classmethod
    def from_env(cls, environ: dict[str, str] | None = None, **overrides: Any) -> Settings:
        env = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        for name in cls.model_fields:
            key = ENV_PREFIX + name.upper()
            if key in env and env[key] != "":
                values[name] = env[key]
        values.update({k: v for k, v in overrides.items() if v is not None})
        try:
            return cls(**values)
        except ValidationError as exc:
            problems = "; ".join(
                f"{ENV_PREFIX}{'.'.join(str(p) for p in e['loc']).upper()}: {e['msg']}"
                for e in exc.errors()
            )
            raise SystemExit(f"invalid configuration: {problems}") from None


def settings_table() -> str:
    """The README's settings table, generated so docs and code cannot drift."""
    rows = ["| variable | default | meaning |", "| --- | --- | --- |"]
    for name, field in Settings.model_fields.items():
        default = "CPU count" if name == "workers" else field.default
        if default in ("", None):
            default = "—"
        rows.append(f"| `{ENV_PREFIX}{name.upper()}` | `{default}` | {field.description} |")
    return "\n".join(rows)

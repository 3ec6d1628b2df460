"""The upload pipeline: body stream -> (hash, framing check, staged blob) -> rows.

Nothing is kept from a refused upload: the staged file is removed on every error path, and the
blob is published before the rows that point at it are committed, so a 2xx never names a blob
that is not there. The body is handled in pieces of at most `_BATCH` bytes, off the event loop.
"""

from __future__ import annotations

import hashlib
import secrets
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import anyio.to_thread
from sqlalchemy import insert
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.datasets.repository import get_config
from service.db import generation, locks
from service.db.engine import reading, transaction
from service.db.models import Episode, IdempotencyRecord
from service.db.types import utcnow
from service.episodes import repository
from service.errors import (
    ChecksumMismatch,
    IdempotencyKeyReused,
    InvalidMcap,
    PayloadTooLarge,
)
from service.events.repository import emit
from service.ingest.metadata import EDIT, EpisodeMeta, merge, parse_success
from service.ingest.scanner import McapScanner, ScanResult
from service.jobs import queue
from service.mcapio.format import FormatError
from service.runtime import Runtime
from service.storage.blobs import StagedBlob, storage_errors

_BATCH = 4 << 20
SHA256_HEADER = "X-Content-SHA256"


def new_episode_id() -> str:
    """32 hex chars: 12 of milliseconds then 20 random, so ids sort by upload time."""
    return f"{int(time.time() * 1000):012x}{secrets.token_hex(10)}"


@dataclass(frozen=True)
class UploadRequest:
    api_key_id: str
    content_length: int | None
    client_sha256: str | None
    idempotency_key: str | None
    overrides: dict[str, str | None]
    # Score a file that ends before its Footer (a recorder that crashed) from its whole
    # records, flagged, instead of refusing it.
    accept_truncated: bool = False


@dataclass(frozen=True)
class UploadResult:
    episode: Episode
    created: bool
    # For a duplicate: (label, stored, this upload's) where they disagree. Nothing changes:
    # known bytes are the stored episode, whose labels only PATCH /episodes/{id} edits.
    differences: list[tuple[str, Any, Any]] = field(default_factory=list)

    def warnings(self) -> list[str]:
        sources = (self.episode.extra or {}).get("label_sources") or {}
        return [
            f"{name}: the stored episode has {stored!r}"
            + (" (edited after upload)" if sources.get(name) == EDIT else "")
            + f", this upload gives {given!r}; kept the stored value "
            f"(PATCH /episodes/{self.episode.id} changes it)"
            for name, stored, given in self.differences
        ]


_COMPARED = ("dataset", "task", "success", "embodiment", "robot_id", "operator")


def duplicate_of(episode: Episode, meta: EpisodeMeta | None, req: UploadRequest) -> UploadResult:
    """The stored episode, with the labels this upload gives that differ from it: all of
    them when the file was read (`meta`), else the ones given with the request."""
    if meta is not None:
        given: dict[str, Any] = {name: getattr(meta, name) for name in _COMPARED}
    else:
        given = {k: v for k, v in req.overrides.items() if v is not None and k in _COMPARED}
        if "success" in given:
            given["success"] = parse_success(given["success"])
    diff = [
        (name, getattr(episode, name), value)
        for name, value in given.items()
        if getattr(episode, name) != value
    ]
    return UploadResult(episode, created=False, differences=diff)


class Sink:
    """Hash, check and stage one upload; runs in a worker thread."""

    def __init__(self, rt: Runtime) -> None:
        self.hasher = hashlib.sha256()
        self.scanner = McapScanner(
            max_metadata_bytes=rt.settings.max_metadata_bytes,
            max_chunk_bytes=rt.settings.max_chunk_bytes,
            max_record_bytes=rt.settings.max_record_bytes,
        )
        self.staged: StagedBlob = rt.blobs.stage()
        self.size = 0

    def absorb(self, data: bytes | memoryview) -> None:
        try:
            self.scanner.feed(data)
        except FormatError as exc:
            raise InvalidMcap(str(exc)) from None
        self.hasher.update(data)
        with storage_errors("storing the upload"):
            self.staged.write(data)

    def finish(self, *, accept_truncated: bool = False) -> ScanResult:
        try:
            return self.scanner.finish(accept_truncated=accept_truncated)
        except FormatError as exc:
            raise InvalidMcap(str(exc)) from None


def check_declared_length(rt: Runtime, req: UploadRequest) -> int:
    """The upload limit; 413 at once when the request's Content-Length is past it."""
    limit = rt.settings.max_upload_bytes
    if req.content_length is not None and req.content_length > limit:
        raise PayloadTooLarge(
            f"the body is {req.content_length} bytes; "
            f"the limit is {limit} (WINNOW_MAX_UPLOAD_BYTES)"
        )
    return limit


async def receive(rt: Runtime, body: AsyncIterator[bytes], req: UploadRequest) -> UploadResult:
    limit = check_declared_length(rt, req)
    if req.idempotency_key and req.client_sha256:
        # A retry that names its bytes can be answered without reading them again.
        earlier = await anyio.to_thread.run_sync(_replay, rt, req, req.client_sha256)
        if earlier is not None:
            return duplicate_of(earlier, None, req)
    upload = _Receiving(rt)
    try:
        # The body's pieces as they came, handed on together (not copied into one buffer
        # and out again: two copies of every byte cost ~0.3 ms an upload of 330 KB).
        pieces: list[bytes] = []
        held = size = 0
        async for piece in body:
            size += len(piece)
            if size > limit:
                raise PayloadTooLarge(
                    f"the body exceeds the limit of {limit} bytes (WINNOW_MAX_UPLOAD_BYTES)"
                )
            pieces.append(piece)
            held += len(piece)
            if held >= _BATCH:
                await anyio.to_thread.run_sync(upload.absorb, pieces)
                pieces, held = [], 0
        # The rest of the body, the checks' verdict and the rows in one trip to a worker
        # thread: most uploads are smaller than one piece, and each trip costs the event loop
        # and a thread a wake-up, ~0.2 ms of CPU on a 2-core machine (an upload made seven).
        return await anyio.to_thread.run_sync(upload.store, pieces, req)
    finally:
        upload.abort()


class _Receiving:
    """One upload's Sink, made at its first bytes (in the worker thread: staging a blob is
    I/O), and what becomes of it."""

    def __init__(self, rt: Runtime) -> None:
        self.rt = rt
        self.sink: Sink | None = None

    def _sink(self) -> Sink:
        if self.sink is None:
            with storage_errors("starting the upload"):
                self.sink = Sink(self.rt)
        return self.sink

    def absorb(self, pieces: list[bytes]) -> None:
        sink = self._sink()
        for data in pieces:
            sink.absorb(data)
            sink.size += len(data)

    def store(self, rest: list[bytes], req: UploadRequest) -> UploadResult:
        if any(rest):
            self.absorb(rest)
        sink = self._sink()
        scan = sink.finish(accept_truncated=req.accept_truncated)
        sha = sink.hasher.hexdigest()
        if req.client_sha256 is not None and req.client_sha256 != sha:
            raise ChecksumMismatch(
                f"{SHA256_HEADER} is {req.client_sha256} but the body hashes to {sha}; "
                "nothing was stored",
                detail={"expected": req.client_sha256, "actual": sha},
            )
        meta = merge(scan.episode, req.overrides, records=scan.metadata)
        return store_one(self.rt, sink, scan, meta, sha, req)

    def abort(self) -> None:
        if self.sink is not None:
            self.sink.staged.abort()  # the staged copy; a published blob stays


def _replay(rt: Runtime, req: UploadRequest, sha: str) -> Episode | None:
    assert req.idempotency_key is not None
    with transaction(rt.factory) as s:
        record = repository.idempotency_record(s, req.api_key_id, req.idempotency_key)
        if record is None:
            return None
        if record.sha256 != sha:
            raise _reused(req.idempotency_key, record.sha256, sha)
        return s.get(Episode, record.episode_id)


def _reused(key: str, earlier: str, now: str) -> IdempotencyKeyReused:
    return IdempotencyKeyReused(
        f"Idempotency-Key {key!r} was used for different bytes",
        detail={"earlier_sha256": earlier, "this_sha256": now},
    )


def store_one(
    rt: Runtime, sink: Sink, scan: ScanResult, meta: EpisodeMeta, sha: str, req: UploadRequest
) -> UploadResult:
    """Publish the blob, then one write transaction adds the rows (or finds an earlier copy).

    The blob is published first, outside the transaction, so a committed row always has its
    blob and no database lock is held while a remote store copies bytes. Content addressing
    makes publishing idempotent; a crash between the two steps leaves an unreferenced blob,
    never a row without one. A deletion of an earlier copy of the same bytes may remove the
    blob in between: the transaction takes its turn with removers (service/db/locks.py) and
    publishes the staged copy again when the blob is gone (the one case where bytes move while
    a transaction is open; otherwise it costs the store one existence check).
    """
    with reading(rt.factory) as s:
        earlier = _earlier(s, req, sha)
        labels = get_config(s, meta.dataset).labels
    if labels:  # the dataset says where its recorder writes labels
        meta = merge(scan.episode, req.overrides, records=scan.metadata, labels=labels)
    if earlier is not None:
        return duplicate_of(earlier, meta, req)
    with storage_errors("publishing the upload"):
        sink.staged.publish(sha)  # kept staged until the rows commit: see below
    try:
        with transaction(rt.factory) as s:
            locks.blob(s, sha, exclusive=False)
            with storage_errors("publishing the upload"):
                if not rt.blobs.exists(sha):  # a remover took it since: ours goes back
                    sink.staged.publish(sha)
            if req.idempotency_key:
                # Without a key, a copy committed since the read above is caught by the
                # unique sha256 index (the IntegrityError below); a key needs its own check.
                earlier = _earlier(s, req, sha)
                if earlier is not None:
                    return duplicate_of(earlier, meta, req)
            episode = new_episode(scan, meta, sha, sink.size, req.api_key_id)
            # Core inserts: the ORM's unit of work costs more than the rows on this path.
            s.connection().execute(insert(Episode), [columns_of(episode)])
            queue.enqueue(s, episode.id, max_attempts=rt.settings.max_attempts)
            emit(s, "uploaded", episode.id, episode.dataset, size_bytes=sink.size)
            _remember_key(s, req, sha, episode.id)
            generation.bump(s, [episode.id])  # last: the counter's lock lasts the commit only
        return UploadResult(episode, created=True)
    except IntegrityError:
        # Two uploads of the same bytes raced (possible where writers do not serialise, as
        # on PostgreSQL); the other one won. Answer with its episode.
        with transaction(rt.factory) as s:
            earlier = _earlier(s, req, sha)
            if earlier is None:
                raise
            return duplicate_of(earlier, meta, req)


def new_episode(scan: ScanResult, meta: EpisodeMeta, sha: str, size: int, key: str) -> Episode:
    """The new episode's row, every column set here (a Core insert applies no ORM default)."""
    extra: dict[str, Any] = dict(meta.extra)
    if scan.profile:
        extra["mcap_profile"] = scan.profile
    if scan.library:
        extra["mcap_library"] = scan.library
    if meta.sources:
        extra["label_sources"] = meta.sources
    if meta.notes:
        extra["label_notes"] = meta.notes
    if scan.truncated is not None:
        extra["truncated"] = scan.truncated.as_dict()
    return Episode(
        id=new_episode_id(),
        sha256=sha,
        size_bytes=size,
        dataset=meta.dataset,
        task=meta.task,
        embodiment=meta.embodiment,
        success=meta.success,
        robot_id=meta.robot_id,
        operator=meta.operator,
        extra=extra,
        metadata_records=scan.metadata,
        status="queued",
        error=None,
        uploaded_by=key,
        created_at=utcnow(),
        scored_at=None,
        change_seq=0,
        cameras=None,
        decoding=None,
    )


def columns_of(episode: Episode) -> dict[str, Any]:
    return {c.key: getattr(episode, c.key) for c in Episode.__table__.columns}


def _earlier(s: Session, req: UploadRequest, sha: str) -> Episode | None:
    """The episode these bytes (or this idempotency key) already produced, if any."""
    if req.idempotency_key:
        record = repository.idempotency_record(s, req.api_key_id, req.idempotency_key)
        if record is not None:
            if record.sha256 != sha:
                raise _reused(req.idempotency_key, record.sha256, sha)
            existing = s.get(Episode, record.episode_id)
            if existing is not None:
                return existing
    existing = repository.by_sha(s, sha)
    if existing is not None:
        _remember_key(s, req, sha, existing.id)
    return existing


def _remember_key(s: Session, req: UploadRequest, sha: str, episode_id: str) -> None:
    if (
        req.idempotency_key
        and repository.idempotency_record(s, req.api_key_id, req.idempotency_key) is None
    ):
        s.add(
            IdempotencyRecord(
                api_key_id=req.api_key_id,
                key=req.idempotency_key,
                sha256=sha,
                episode_id=episode_id,
            )
        )

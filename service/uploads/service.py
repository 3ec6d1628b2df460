"""Resumable uploads: creating, loading, appending, finishing (ingest through the same
pipeline as `POST /episodes`), terminating and sweeping. Rows through the repository, bytes
through `parts`; every error carries the tus headers (`tus_error`)."""

from __future__ import annotations

import datetime as dt
import secrets
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import anyio.to_thread
from fastapi import Request
from starlette.requests import ClientDisconnect

from service.db.engine import reading, transaction
from service.db.models import ApiKey, ResumableUpload
from service.db.types import utcnow
from service.errors import (
    Gone,
    Locked,
    NotFound,
    PayloadTooLarge,
    UploadChecksumMismatch,
    WinnowError,
)
from service.ingest.upload import UploadRequest, receive
from service.runtime import Runtime
from service.storage.blobs import storage_errors
from service.uploads import parts, repository, tus
from service.uploads.tus import TUS, tus_error


def root(rt: Runtime) -> Path:
    return rt.settings.data_dir / "uploads"


def load(rt: Runtime, key: ApiKey, upload_id: str) -> ResumableUpload:
    with reading(rt.factory) as s:
        row = s.get(ResumableUpload, upload_id)
    # Someone else's upload is reported missing, not forbidden: ids are not to be probed.
    if row is None or (row.api_key_id != key.id and key.role != "admin"):
        raise tus_error(NotFound(f"no upload {upload_id!r}"))
    if row.expires_at < utcnow() and row.episode_id is None:
        raise tus_error(Gone(f"upload {upload_id} expired at {row.expires_at.isoformat()}"))
    return row


def create(rt: Runtime, key: ApiKey, length: int, meta: dict[str, str]) -> tuple[str, dt.datetime]:
    """A new upload: its row, then its (empty) part file. Returns (id, expiry)."""
    upload_id = secrets.token_hex(16)
    now = utcnow()
    expires = now + dt.timedelta(seconds=rt.settings.upload_expire_seconds)
    # The row first: a sweep never takes a part file whose row exists.
    with transaction(rt.factory) as s:
        repository.add(
            s,
            upload_id=upload_id,
            api_key_id=key.id,
            length=length,
            meta=meta,
            created_at=now,
            expires_at=expires,
        )
    try:
        with storage_errors("creating the upload"):
            parts.create(root(rt), upload_id)
    except WinnowError as exc:
        with transaction(rt.factory) as s:
            repository.remove(s, [upload_id])
        raise tus_error(exc) from None
    sweep(rt)
    return upload_id, expires


def terminate(rt: Runtime, upload_id: str) -> None:
    try:
        with parts.locked(root(rt), upload_id):
            with transaction(rt.factory) as s:
                repository.remove(s, [upload_id])
            parts.remove(root(rt), upload_id)
    except parts.Busy:
        raise tus_error(Locked(f"upload {upload_id} is being written")) from None
    except FileNotFoundError:
        with transaction(rt.factory) as s:
            repository.remove(s, [upload_id])


async def receive_chunk(
    rt: Runtime,
    request: Request,
    f: Any,
    row: ResumableUpload,
    checksum: tuple[str, bytes] | None,
) -> int | None:
    """Write the body at the stored offset; return the new durable offset, or None if the
    client disconnected (what arrived is kept, unless a checksum could not be verified)."""
    start = row.received
    hasher = tus.CHECKSUMS[checksum[0]]() if checksum else None
    written = 0
    await anyio.to_thread.run_sync(f.truncate, start)  # drop bytes past the last durable offset
    f.seek(start)

    def write(data: bytes) -> None:
        f.write(data)
        if hasher is not None:
            hasher.update(data)

    try:
        async for piece in request.stream():
            if start + written + len(piece) > row.length:
                await anyio.to_thread.run_sync(parts.settle, f, start)
                raise tus_error(
                    PayloadTooLarge(
                        f"the body goes past Upload-Length {row.length}",
                        headers={"Upload-Offset": str(start)},
                    )
                )
            await anyio.to_thread.run_sync(write, piece)
            written += len(piece)
    except ClientDisconnect:
        keep = start if hasher is not None else start + written
        await anyio.to_thread.run_sync(parts.settle, f, keep)
        await anyio.to_thread.run_sync(_advance, rt, row, start, keep)
        return None
    if checksum is not None and hasher is not None and hasher.digest() != checksum[1]:
        await anyio.to_thread.run_sync(parts.settle, f, start)
        raise tus_error(
            UploadChecksumMismatch(
                f"the chunk does not match its {checksum[0]} Upload-Checksum; nothing was "
                f"stored, the offset stays {start}",
                headers={"Upload-Offset": str(start)},
            )
        )
    end = start + written
    await anyio.to_thread.run_sync(parts.settle, f, end)  # durable before it is reported
    await anyio.to_thread.run_sync(_advance, rt, row, start, end)
    return end


def _advance(rt: Runtime, row: ResumableUpload, start: int, end: int) -> None:
    expires = utcnow() + dt.timedelta(seconds=rt.settings.upload_expire_seconds)
    with transaction(rt.factory) as s:
        repository.advance(s, row.id, start, end, expires)
    row.expires_at = expires


async def finish(rt: Runtime, m: Any, row: ResumableUpload) -> dict[str, str]:
    """The last byte arrived: ingest the file like a one-shot upload, then forget the bytes.
    Returns the headers of the completing PATCH's response (which episode it became)."""
    meta = dict(row.meta or {})
    sha = meta.get("sha256", "").strip().lower() or None
    req = UploadRequest(
        api_key_id=row.api_key_id,
        content_length=row.length,
        client_sha256=sha,
        # Retrying a finished upload (an empty PATCH at the end) cannot ingest it twice.
        idempotency_key=f"tus:{row.id}",
        overrides={k: meta.get(k) for k in tus.EPISODE_KEYS},
        accept_truncated=tus.accepts_truncated(meta),
    )
    part_root = root(rt)

    async def body() -> AsyncIterator[bytes]:
        chunks = parts.pieces(part_root, row.id, row.length)
        while True:
            piece = await anyio.to_thread.run_sync(next, chunks, None)
            if piece is None:
                return
            yield piece

    try:
        result = await receive(rt, body(), req)
    except WinnowError as exc:
        m.uploads.labels("rejected").inc()
        if exc.status_code < 500:
            # The file is complete and bad: no retry can help, so its bytes go.
            await anyio.to_thread.run_sync(_forget, rt, row, None, exc.message)
        raise tus_error(exc) from None
    m.uploads.labels("accepted" if result.created else "duplicate").inc()
    if result.created:
        m.upload_bytes.inc(row.length)
    await anyio.to_thread.run_sync(_forget, rt, row, result.episode.id, None)
    headers = {
        **TUS,
        "Upload-Offset": str(row.length),
        "Winnow-Episode-Id": result.episode.id,
        "Location": f"/episodes/{result.episode.id}",
    }
    if not result.created:
        headers["Winnow-Duplicate"] = "true"
        if result.differences:  # the labels it gives that the stored episode does not have
            headers["Winnow-Differences"] = ",".join(name for name, _s, _g in result.differences)
    return headers


def _forget(rt: Runtime, row: ResumableUpload, episode_id: str | None, error: str | None) -> None:
    """Drop the bytes; keep the row (until it expires) so HEAD can name the episode."""
    with transaction(rt.factory) as s:
        repository.finished(s, row.id, episode_id, error, row.length)
    parts.remove(root(rt), row.id)
    row.episode_id = episode_id


def sweep(rt: Runtime) -> int:
    """Delete expired uploads and their bytes, and bytes no row claims (crash leftovers).
    Runs at service start and whenever an upload is created."""
    part_root = root(rt)
    with transaction(rt.factory) as s:
        expired = repository.expired(s, utcnow())
        if expired:
            repository.remove(s, expired)
        keep = repository.all_ids(s)
    for upload_id in expired:
        parts.remove(part_root, upload_id)
    return len(expired) + parts.sweep(part_root, keep)

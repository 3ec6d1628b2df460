"""`/uploads`: the tus 1.0 core protocol with the creation, checksum, expiration and
termination extensions. Existing tus clients (tuspy, tus-js-client, Uppy) work unmodified with
`Authorization: Bearer <robot key>` added to their headers.

- `POST /uploads` with `Upload-Length` and `Upload-Metadata` (dataset, task, ... as in
  `POST /episodes`; optional `sha256` of the whole file) → 201 and a `Location`.
- `HEAD /uploads/{id}` → `Upload-Offset`: only bytes already fsynced are counted.
- `PATCH /uploads/{id}` with `Upload-Offset` and `application/offset+octet-stream` appends; a
  stale offset is 409; with `Upload-Checksum` a mismatching chunk is 460 and the offset stays.
  The PATCH that completes the upload also ingests it; its response carries
  `Winnow-Episode-Id` (and `Winnow-Duplicate: true` for bytes already stored).
- `DELETE /uploads/{id}` drops an unfinished upload.
"""

from __future__ import annotations

import datetime as dt
import secrets
from collections.abc import AsyncIterator
from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Header, Request
from fastapi.responses import Response
from sqlalchemy import delete, select, update
from starlette.requests import ClientDisconnect

from service.api.deps import MetricsDep, RuntimeDep, Uploader
from service.db.engine import reading, transaction
from service.db.models import ApiKey, ResumableUpload
from service.db.types import utcnow
from service.errors import (
    BadRequest,
    Conflict,
    Gone,
    Locked,
    NotFound,
    PayloadTooLarge,
    PreconditionFailed,
    StorageUnavailable,
    UnsupportedMediaType,
    UploadChecksumMismatch,
    WinnowError,
)
from service.ingest.metadata import parse_success
from service.ingest.upload import UploadRequest, receive
from service.runtime import Runtime
from service.storage.blobs import is_sha256, storage_errors
from service.uploads import parts, tus

router = APIRouter(prefix="/uploads", tags=["uploads"])
TUS = {"Tus-Resumable": tus.VERSION}
_PIECE = 1 << 20


def _err(exc: WinnowError) -> WinnowError:
    exc.headers = {**TUS, **(exc.headers or {})}
    return exc


def _check_version(tus_resumable: str | None) -> None:
    if tus_resumable != tus.VERSION:
        raise _err(
            PreconditionFailed(
                f"Tus-Resumable must be {tus.VERSION}, got {tus_resumable!r}",
                headers={"Tus-Version": tus.VERSION},
            )
        )


def _root(rt: Runtime) -> Any:
    return rt.settings.data_dir / "uploads"


def _load(rt: Runtime, key: ApiKey, upload_id: str) -> ResumableUpload:
    with reading(rt.factory) as s:
        row = s.get(ResumableUpload, upload_id)
    # Someone else's upload is reported missing, not forbidden: ids are not to be probed.
    if row is None or (row.api_key_id != key.id and key.role != "admin"):
        raise _err(NotFound(f"no upload {upload_id!r}"))
    if row.expires_at < utcnow() and row.episode_id is None:
        raise _err(Gone(f"upload {upload_id} expired at {row.expires_at.isoformat()}"))
    return row


def _state_headers(row: ResumableUpload) -> dict[str, str]:
    h = {
        **TUS,
        "Upload-Offset": str(row.received),
        "Upload-Length": str(row.length),
        "Cache-Control": "no-store",
    }
    if row.episode_id is None:
        h["Upload-Expires"] = tus.http_date(row.expires_at)
    else:
        h["Winnow-Episode-Id"] = row.episode_id
    return h


@router.options("", include_in_schema=False)
@router.options("/{upload_id}", include_in_schema=False)
def discover(rt: RuntimeDep) -> Response:
    return Response(
        status_code=204,
        headers={
            **TUS,
            "Tus-Version": tus.VERSION,
            "Tus-Extension": tus.EXTENSIONS,
            "Tus-Max-Size": str(rt.settings.max_upload_bytes),
            "Tus-Checksum-Algorithm": ",".join(tus.CHECKSUMS),
        },
    )


@router.post("", status_code=201, summary="Create a resumable (tus) upload")
def create(
    rt: RuntimeDep,
    key: Uploader,
    tus_resumable: Annotated[str | None, Header()] = None,
    upload_length: Annotated[str | None, Header()] = None,
    upload_metadata: Annotated[str | None, Header()] = None,
    upload_defer_length: Annotated[str | None, Header()] = None,
) -> Response:
    _check_version(tus_resumable)
    try:
        if upload_defer_length is not None:
            raise tus.ProtocolError("Upload-Defer-Length is not supported: send Upload-Length")
        length = tus.parse_length(upload_length, "Upload-Length")
        meta = tus.parse_metadata(upload_metadata)
    except tus.ProtocolError as exc:
        raise _err(BadRequest(str(exc))) from None
    if length > rt.settings.max_upload_bytes:
        raise _err(
            PayloadTooLarge(
                f"Upload-Length {length} is over the limit of {rt.settings.max_upload_bytes}"
            )
        )
    if length == 0:
        raise _err(BadRequest("an empty file is not an MCAP episode"))
    unknown = set(meta) - set(tus.EPISODE_KEYS) - set(tus.OTHER_KEYS)
    if unknown:
        raise _err(
            BadRequest(
                f"unknown Upload-Metadata key(s): {', '.join(sorted(unknown))}; known: "
                f"{', '.join(tus.EPISODE_KEYS + tus.OTHER_KEYS)}"
            )
        )
    try:
        parse_success(meta.get("success"))
    except WinnowError as exc:
        raise _err(exc) from None
    if "sha256" in meta and not is_sha256(meta["sha256"].strip().lower()):
        raise _err(BadRequest("Upload-Metadata sha256 must be 64 hex characters"))
    upload_id = secrets.token_hex(16)
    now = utcnow()
    expires = now + dt.timedelta(seconds=rt.settings.upload_expire_seconds)
    # The row first: a sweep never takes a part file whose row exists.
    with transaction(rt.factory) as s:
        s.add(
            ResumableUpload(
                id=upload_id,
                api_key_id=key.id,
                length=length,
                received=0,
                meta=meta,
                created_at=now,
                expires_at=expires,
            )
        )
    try:
        with storage_errors("creating the upload"):
            parts.create(_root(rt), upload_id)
    except WinnowError as exc:
        with transaction(rt.factory) as s:
            s.execute(delete(ResumableUpload).where(ResumableUpload.id == upload_id))
        raise _err(exc) from None
    _sweep_expired(rt)
    return Response(
        status_code=201,
        headers={
            **TUS,
            "Location": f"/uploads/{upload_id}",
            "Upload-Expires": tus.http_date(expires),
        },
    )


@router.head("/{upload_id}", summary="How much of the upload is durably stored")
def status(
    rt: RuntimeDep,
    key: Uploader,
    upload_id: str,
    tus_resumable: Annotated[str | None, Header()] = None,
) -> Response:
    _check_version(tus_resumable)
    row = _load(rt, key, upload_id)
    return Response(status_code=200, headers=_state_headers(row))


@router.delete("/{upload_id}", status_code=204, summary="Drop an unfinished upload")
def terminate(
    rt: RuntimeDep,
    key: Uploader,
    upload_id: str,
    tus_resumable: Annotated[str | None, Header()] = None,
) -> Response:
    _check_version(tus_resumable)
    _load(rt, key, upload_id)
    try:
        with parts.locked(_root(rt), upload_id):
            with transaction(rt.factory) as s:
                s.execute(delete(ResumableUpload).where(ResumableUpload.id == upload_id))
            parts.remove(_root(rt), upload_id)
    except parts.Busy:
        raise _err(Locked(f"upload {upload_id} is being written")) from None
    except FileNotFoundError:
        with transaction(rt.factory) as s:
            s.execute(delete(ResumableUpload).where(ResumableUpload.id == upload_id))
    return Response(status_code=204, headers=TUS)


@router.patch(
    "/{upload_id}",
    status_code=204,
    summary="Append bytes at Upload-Offset",
    openapi_extra={
        "requestBody": {
            "content": {tus.OFFSET_CONTENT_TYPE: {"schema": {"type": "string", "format": "binary"}}}
        }
    },
)
async def append(
    request: Request,
    rt: RuntimeDep,
    m: MetricsDep,
    key: Uploader,
    upload_id: str,
    tus_resumable: Annotated[str | None, Header()] = None,
    upload_offset: Annotated[str | None, Header()] = None,
    upload_checksum: Annotated[str | None, Header()] = None,
    content_type: Annotated[str | None, Header()] = None,
) -> Response:
    _check_version(tus_resumable)
    if (content_type or "").split(";")[0].strip().lower() != tus.OFFSET_CONTENT_TYPE:
        raise _err(UnsupportedMediaType(f"PATCH needs Content-Type: {tus.OFFSET_CONTENT_TYPE}"))
    try:
        offset = tus.parse_length(upload_offset, "Upload-Offset")
        checksum = tus.parse_checksum(upload_checksum) if upload_checksum else None
    except tus.ProtocolError as exc:
        raise _err(BadRequest(str(exc))) from None
    row = await anyio.to_thread.run_sync(_load, rt, key, upload_id)
    if row.error is not None:
        raise _err(Conflict(f"upload {upload_id} was refused when it completed: {row.error}"))
    if row.episode_id is not None and offset == row.length:
        return Response(status_code=204, headers=_state_headers(row))  # a retried last PATCH
    if offset != row.received:
        raise _err(
            Conflict(
                f"Upload-Offset is {offset} but {row.received} bytes are stored; "
                "send HEAD and resume from there",
                headers={"Upload-Offset": str(row.received)},
            )
        )
    root = _root(rt)
    try:
        with parts.locked(root, upload_id) as f, storage_errors("storing the upload chunk"):
            received = await _receive(rt, request, f, row, checksum)
            if received is None:  # the client went away
                return Response(status_code=204, headers=TUS)
            row.received = received
            if received == row.length:
                return await _finish(rt, m, row)
    except parts.Busy:
        raise _err(Locked(f"another request is writing upload {upload_id}")) from None
    except WinnowError as exc:
        raise _err(exc) from None
    except FileNotFoundError:
        raise _err(
            StorageUnavailable(
                f"the bytes of upload {upload_id} are not on this server; with several API "
                "replicas, share WINNOW_DATA_DIR or route /uploads/{id} to one replica"
            )
        ) from None
    return Response(status_code=204, headers=_state_headers(row))


async def _receive(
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
                raise _err(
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
        raise _err(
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
        s.execute(
            update(ResumableUpload)
            .where(ResumableUpload.id == row.id, ResumableUpload.received == start)
            .values(received=end, expires_at=expires)
        )
    row.expires_at = expires


async def _finish(rt: Runtime, m: Any, row: ResumableUpload) -> Response:
    """The last byte arrived: ingest the file like a one-shot upload, then forget the bytes."""
    meta = dict(row.meta or {})
    sha = meta.get("sha256", "").strip().lower() or None
    req = UploadRequest(
        api_key_id=row.api_key_id,
        content_length=row.length,
        client_sha256=sha,
        # Retrying a finished upload (an empty PATCH at the end) cannot ingest it twice.
        idempotency_key=f"tus:{row.id}",
        overrides={k: meta.get(k) for k in tus.EPISODE_KEYS},
    )
    root = _root(rt)

    async def body() -> AsyncIterator[bytes]:
        chunks = parts.pieces(root, row.id, row.length)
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
        raise _err(exc) from None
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
    return Response(status_code=204, headers=headers)


def _forget(rt: Runtime, row: ResumableUpload, episode_id: str | None, error: str | None) -> None:
    """Drop the bytes; keep the row (until it expires) so HEAD can name the episode."""
    with transaction(rt.factory) as s:
        s.execute(
            update(ResumableUpload)
            .where(ResumableUpload.id == row.id)
            .values(episode_id=episode_id, error=error, received=row.length)
        )
    parts.remove(_root(rt), row.id)
    row.episode_id = episode_id


def _sweep_expired(rt: Runtime) -> int:
    """Delete expired uploads and their bytes, and bytes no row claims (crash leftovers)."""
    now = utcnow()
    root = _root(rt)
    with transaction(rt.factory) as s:
        expired = list(
            s.scalars(select(ResumableUpload.id).where(ResumableUpload.expires_at < now))
        )
        if expired:
            s.execute(delete(ResumableUpload).where(ResumableUpload.id.in_(expired)))
        keep = set(s.scalars(select(ResumableUpload.id)))
    for upload_id in expired:
        parts.remove(root, upload_id)
    return len(expired) + parts.sweep(root, keep)


def sweep(rt: Runtime) -> int:
    """At service start: expired uploads and orphaned bytes go."""
    return _sweep_expired(rt)

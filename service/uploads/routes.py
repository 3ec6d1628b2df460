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

from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Header, Request
from fastapi.responses import Response

from service.api.deps import MetricsDep, RuntimeDep, Uploader
from service.errors import (
    BadRequest,
    Conflict,
    Locked,
    PayloadTooLarge,
    PreconditionFailed,
    StorageUnavailable,
    UnsupportedMediaType,
    WinnowError,
)
from service.ingest.metadata import parse_success
from service.storage.blobs import is_sha256, storage_errors
from service.uploads import parts, service, tus
from service.uploads.schemas import state_headers
from service.uploads.tus import TUS, tus_error

router = APIRouter(prefix="/uploads", tags=["uploads"])
_PIECE = 1 << 20


def _check_version(tus_resumable: str | None) -> None:
    if tus_resumable != tus.VERSION:
        raise tus_error(
            PreconditionFailed(
                f"Tus-Resumable must be {tus.VERSION}, got {tus_resumable!r}",
                headers={"Tus-Version": tus.VERSION},
            )
        )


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
        tus.accepts_truncated(meta)
    except tus.ProtocolError as exc:
        raise tus_error(BadRequest(str(exc))) from None
    if length > rt.settings.max_upload_bytes:
        raise tus_error(
            PayloadTooLarge(
                f"Upload-Length {length} is over the limit of {rt.settings.max_upload_bytes}"
            )
        )
    if length == 0:
        raise tus_error(BadRequest("an empty file is not an MCAP episode"))
    unknown = set(meta) - set(tus.EPISODE_KEYS) - set(tus.OTHER_KEYS)
    if unknown:
        raise tus_error(
            BadRequest(
                f"unknown Upload-Metadata key(s): {', '.join(sorted(unknown))}; known: "
                f"{', '.join(tus.EPISODE_KEYS + tus.OTHER_KEYS)}"
            )
        )
    try:
        parse_success(meta.get("success"))
    except WinnowError as exc:
        raise tus_error(exc) from None
    if "sha256" in meta and not is_sha256(meta["sha256"].strip().lower()):
        raise tus_error(BadRequest("Upload-Metadata sha256 must be 64 hex characters"))
    upload_id, expires = service.create(rt, key, length, meta)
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
    row = service.load(rt, key, upload_id)
    return Response(status_code=200, headers=state_headers(row))


@router.delete("/{upload_id}", status_code=204, summary="Drop an unfinished upload")
def terminate(
    rt: RuntimeDep,
    key: Uploader,
    upload_id: str,
    tus_resumable: Annotated[str | None, Header()] = None,
) -> Response:
    _check_version(tus_resumable)
    service.load(rt, key, upload_id)
    service.terminate(rt, upload_id)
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
        raise tus_error(
            UnsupportedMediaType(f"PATCH needs Content-Type: {tus.OFFSET_CONTENT_TYPE}")
        )
    try:
        offset = tus.parse_length(upload_offset, "Upload-Offset")
        checksum = tus.parse_checksum(upload_checksum) if upload_checksum else None
    except tus.ProtocolError as exc:
        raise tus_error(BadRequest(str(exc))) from None
    row = await anyio.to_thread.run_sync(service.load, rt, key, upload_id)
    if row.error is not None:
        raise tus_error(Conflict(f"upload {upload_id} was refused when it completed: {row.error}"))
    if row.episode_id is not None and offset == row.length:
        return Response(status_code=204, headers=state_headers(row))  # a retried last PATCH
    if offset != row.received:
        raise tus_error(
            Conflict(
                f"Upload-Offset is {offset} but {row.received} bytes are stored; "
                "send HEAD and resume from there",
                headers={"Upload-Offset": str(row.received)},
            )
        )
    try:
        with (
            parts.locked(service.root(rt), upload_id) as f,
            storage_errors("storing the upload chunk"),
        ):
            received = await service.receive_chunk(rt, request, f, row, checksum)
            if received is None:  # the client went away
                return Response(status_code=204, headers=TUS)
            row.received = received
            if received == row.length:
                return Response(status_code=204, headers=await service.finish(rt, m, row))
    except parts.Busy:
        raise tus_error(Locked(f"another request is writing upload {upload_id}")) from None
    except WinnowError as exc:
        raise tus_error(exc) from None
    except FileNotFoundError:
        raise tus_error(
            StorageUnavailable(
                f"the bytes of upload {upload_id} are not on this server; with several API "
                "replicas, share WINNOW_DATA_DIR or route /uploads/{id} to one replica"
            )
        ) from None
    return Response(status_code=204, headers=state_headers(row))

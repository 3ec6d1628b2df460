"""Export endpoints: a stored manifest written as a LeRobot or robomimic dataset."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Path, Response
from fastapi.responses import StreamingResponse

from service.api.deps import Reader, RuntimeDep
from service.api.downloads import blob_response
from service.exports import service
from service.exports.schemas import ExportIn, ExportOut

router = APIRouter(tags=["exports"])
ExportId = Annotated[str, Path(min_length=64, max_length=64, pattern=r"^[0-9a-f]{64}$")]


@router.post(
    "/mixes/{mix_id}/exports",
    response_model=ExportOut,
    status_code=202,
    summary="Write a stored manifest as a LeRobot v3.0 / v2.1 or robomimic HDF5 dataset (a job)",
    responses={200: {"description": "the same manifest and options were exported already"}},
)
def start(
    rt: RuntimeDep, key: Reader, mix_id: str, body: ExportIn, response: Response
) -> ExportOut:
    """The same manifest and options always name the same export, and give byte-identical
    files: asking again returns it (200) instead of starting another. Poll `links.self`;
    `exported` / `export_failed` events arrive on `/events`. What each format holds:
    docs/exports.md."""
    export, queued = service.start(rt, mix_id, body, key.id)
    if not queued:
        response.status_code = 200
    return export


@router.get(
    "/mixes/{mix_id}/exports", response_model=list[ExportOut], summary="A manifest's exports"
)
def of_mix(rt: RuntimeDep, _: Reader, mix_id: str) -> list[ExportOut]:
    return service.of_mix(rt, mix_id)


@router.get(
    "/exports/{export_id}", response_model=ExportOut, summary="An export: state, progress, report"
)
def one(rt: RuntimeDep, _: Reader, export_id: ExportId) -> ExportOut:
    return service.one(rt, export_id)


@router.get(
    "/exports/{export_id}/archive",
    summary="Download a finished export as a tar (supports HTTP Range, to resume)",
    response_class=StreamingResponse,
    responses={206: {"description": "partial content"}, 409: {"description": "not done yet"}},
)
def archive(
    rt: RuntimeDep,
    _: Reader,
    export_id: ExportId,
    range: Annotated[str | None, Header()] = None,
) -> StreamingResponse:
    row = service.archive(rt, export_id)
    assert row.sha256 is not None and row.size_bytes is not None
    return blob_response(
        rt.blobs,
        row.sha256,
        row.size_bytes,
        range,
        filename=f"{row.mix_id[:12]}-{row.format}.tar",
        media_type="application/x-tar",
    )

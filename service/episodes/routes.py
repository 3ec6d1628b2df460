"""Episode endpoints: thin — parse, authorise, call the service, shape the response."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, Query, Request, Response
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, Field

from service.api.deps import (
    Admin,
    Authenticated,
    EpisodeDep,
    JudgeDep,
    MetricsDep,
    Reader,
    Reviewer,
    RuntimeDep,
    Uploader,
)
from service.api.downloads import blob_response
from service.api.params import aware, csv
from service.auth import keys
from service.episodes import editing, frames, repository, service
from service.episodes.schemas import (
    BatchOut,
    BulkEditIn,
    BulkOut,
    BulkReviewIn,
    DeleteOut,
    Difference,
    EditOut,
    EpisodeOut,
    EpisodePage,
    EpisodePatchIn,
    InspectOut,
    SeriesOut,
    UploadOut,
)
from service.errors import (
    BadRequest,
    Forbidden,
    UnsupportedMediaType,
    WinnowError,
)
from service.ingest.batch import items_of, receive_batch
from service.ingest.metadata import check_overrides, parse_success
from service.ingest.upload import SHA256_HEADER, UploadRequest, receive
from service.storage.blobs import is_sha256

router = APIRouter(tags=["episodes"])

_FORM_TYPES = ("multipart/form-data", "application/x-www-form-urlencoded", "application/json")


async def upload_labels(  # async: no I/O, so no worker-thread trip (service/api/deps.py)
    dataset: str | None = None,
    task: str | None = None,
    embodiment: str | None = None,
    success: str | None = None,
    robot_id: str | None = None,
    operator: str | None = None,
) -> dict[str, str | None]:
    """The labels an upload's query gives, over the file's own `episode` record."""
    return {
        "dataset": dataset,
        "task": task,
        "embodiment": embodiment,
        "success": success,
        "robot_id": robot_id,
        "operator": operator,
    }


UploadLabels = Annotated[dict[str, str | None], Depends(upload_labels)]
AcceptTruncated = Annotated[
    bool,
    Query(
        description="a file that ends before its Footer (a recorder that crashed) is scored "
        "from its whole records and flagged `truncated_file`, instead of refused with 400"
    ),
]


def _raw_body(request: Request, what: str, media_type: str) -> None:
    content_type = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if content_type in _FORM_TYPES:
        raise UnsupportedMediaType(
            f"send {what} as the raw body ({media_type}), not {content_type}"
        )


def _declared_length(request: Request) -> int | None:
    length = request.headers.get("content-length")
    return int(length) if length and length.isdigit() else None


@router.post(
    "/episodes",
    status_code=202,
    response_model=UploadOut,
    summary="Upload one episode as a raw MCAP body",
    responses={200: {"model": UploadOut, "description": "these bytes were uploaded before"}},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        }
    },
)
async def upload(
    request: Request,
    rt: RuntimeDep,
    m: MetricsDep,
    key: Uploader,
    labels: UploadLabels,
    accept_truncated: AcceptTruncated = False,
    idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
    x_content_sha256: Annotated[
        str | None, Header(description="hex sha256 of the body; a mismatch stores nothing")
    ] = None,
) -> JSONResponse:
    try:
        _raw_body(request, "the MCAP file", "application/octet-stream")
        sha = x_content_sha256.strip().lower() if x_content_sha256 else None
        if sha is not None and not is_sha256(sha):
            raise BadRequest(f"{SHA256_HEADER} must be 64 hex characters")
        parse_success(labels["success"])
        req = UploadRequest(
            api_key_id=key.id,
            content_length=_declared_length(request),
            client_sha256=sha,
            idempotency_key=idempotency_key or None,
            overrides=labels,
            accept_truncated=accept_truncated,
        )
        result = await receive(rt, request.stream(), req)
    except WinnowError:
        m.uploads.labels("rejected").inc()
        raise
    m.uploads.labels("accepted" if result.created else "duplicate").inc()
    if result.created:
        m.upload_bytes.inc(result.episode.size_bytes)
    body = UploadOut(
        **EpisodeOut.of(result.episode).model_dump(),
        duplicate=not result.created,
        differences=[
            Difference(field=name, stored=stored, uploaded=given)
            for name, stored, given in result.differences
        ],
        warnings=result.warnings(),
    )
    return JSONResponse(
        body.model_dump(mode="json"),
        status_code=202 if result.created else 200,
        headers={"Location": f"/episodes/{result.episode.id}"},
    )


@router.post(
    "/episodes/batch",
    response_model=BatchOut,
    summary="Upload many episodes as one tar archive of MCAP files (for importers)",
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/x-tar": {"schema": {"type": "string", "format": "binary"}}},
        }
    },
)
async def upload_batch(
    request: Request,
    rt: RuntimeDep,
    m: MetricsDep,
    key: Uploader,
    labels: UploadLabels,
    accept_truncated: AcceptTruncated = False,
) -> BatchOut:
    """Each file is checked and judged as `POST /episodes` judges one, and answered in
    `items`: a bad file is refused alone. The labels given here apply to every file. A
    damaged archive (a bad header, a body that ends inside a file) stops the request with
    400 `invalid_archive`; the files stored before it are named in its detail. At most 1,000
    files, and `WINNOW_MAX_UPLOAD_BYTES` in all."""
    _raw_body(request, "the tar archive", "application/x-tar")
    req = UploadRequest(
        api_key_id=key.id,
        content_length=_declared_length(request),
        client_sha256=None,
        idempotency_key=None,
        overrides=labels,
        accept_truncated=accept_truncated,
    )
    check_overrides(req.overrides)
    try:
        result = await receive_batch(rt, request.stream(), req)
    except WinnowError:
        m.uploads.labels("rejected").inc()
        raise
    items = items_of(result.entries)
    for entry in result.entries:
        if entry.result is None:
            m.uploads.labels("rejected").inc()
        elif entry.result.created:
            m.uploads.labels("accepted").inc()
            m.upload_bytes.inc(entry.result.episode.size_bytes)
        else:
            m.uploads.labels("duplicate").inc()
    return BatchOut(
        stored=sum(i["status"] == 202 for i in items),
        duplicates=sum(i["status"] == 200 for i in items),
        refused=sum(i["status"] >= 400 for i in items),
        items=items,  # dicts, validated into BatchItem
    )


class KnownIn(BaseModel):
    sha256: list[str] = Field(max_length=1000, description="file hashes to look up")


@router.post(
    "/episodes/known",
    response_model=dict[str, str],
    summary="Which of these file hashes are already stored (sha256 → episode id)",
)
def known(rt: RuntimeDep, key: Authenticated, body: KnownIn) -> dict[str, str]:
    """For uploaders deciding what to send: a robot key may ask, and learns only ids."""
    if not (keys.allows(key.role, "upload") or keys.allows(key.role, "read")):
        raise Forbidden(f"a {key.role} key can neither upload nor read")
    hashes = sorted({h.strip().lower() for h in body.sha256 if is_sha256(h.strip().lower())})
    return service.known(rt, hashes)


@router.get("/episodes", response_model=EpisodePage, summary="List episodes, newest last")
def list_episodes(
    rt: RuntimeDep,
    _: Reader,
    judge: JudgeDep,
    dataset: Annotated[str | None, Query(description="comma-separated")] = None,
    status: Annotated[str | None, Query(description="comma-separated")] = None,
    embodiment: Annotated[str | None, Query(description="comma-separated")] = None,
    robot_id: Annotated[str | None, Query(description="comma-separated")] = None,
    task: str | None = None,
    success: Annotated[str | None, Query(description="true, false or unknown")] = None,
    created_after: dt.datetime | None = None,
    created_before: dt.datetime | None = None,
    flagged: Annotated[
        bool | None, Query(description="true: only flagged; false: only unflagged")
    ] = None,
    reason: Annotated[
        str | None, Query(description="comma-separated flag reasons; implies flagged=true")
    ] = None,
    sort: Annotated[
        Literal["created", "quality", "jerk", "length"],
        Query(description="created (upload order) or a metric, ascending: quality = worst first"),
    ] = "created",
    reviewed: Annotated[
        bool | None, Query(description="true: only with a curator's verdict; false: only without")
    ] = None,
    sha256: Annotated[
        str | None, Query(description="comma-separated file hashes: which are already stored")
    ] = None,
    cursor: str | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> EpisodePage:
    f = repository.EpisodeFilter(
        dataset=csv(dataset),
        status=csv(status),
        embodiment=csv(embodiment),
        robot_id=csv(robot_id),
        task=task,
        success=None if success in (None, "unknown") else parse_success(success),
        success_unknown=success == "unknown",
        created_after=aware(created_after),
        created_before=aware(created_before),
        reviewed=reviewed,
        sha256=[h.lower() for h in csv(sha256)],
    )
    return service.page(
        rt,
        f,
        reasons=csv(reason),
        flagged=flagged,
        cursor=cursor,
        limit=limit,
        sort=sort,
        judge=judge,
    )


@router.get("/episodes/{episode_id}", response_model=EpisodeOut, summary="One episode")
def get_episode(rt: RuntimeDep, _: Reader, judge: JudgeDep, episode_id: str) -> EpisodeOut:
    return service.one(rt, episode_id, judge)


@router.get(
    "/episodes/{episode_id}/series",
    response_model=SeriesOut,
    summary="The mapped streams over time, downsampled for plotting, with marked positions",
)
def get_series(
    rt: RuntimeDep,
    _: Reader,
    episode_id: str,
    points: Annotated[int, Query(ge=10, le=20000, description="rows to keep per stream")] = 1000,
) -> SeriesOut:
    return service.streams(rt, episode_id, points)


@router.get(
    "/episodes/{episode_id}/inspect",
    response_model=InspectOut,
    response_model_by_alias=True,
    summary="What the stored file holds, and a suggested dataset config with its reasons",
)
def inspect(rt: RuntimeDep, _: Reader, episode_id: str) -> InspectOut:
    """The same report as `winnow-client inspect FILE.mcap`, for a stored episode."""
    return InspectOut.model_validate(service.inspect(rt, episode_id))


@router.get(
    "/episodes/{episode_id}/frames",
    summary="A camera frame as a JPEG thumbnail: the one nearest a time on the action plots",
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "the frame"}},
)
def get_frame(
    rt: RuntimeDep,
    _: Reader,
    episode: EpisodeDep,
    topic: Annotated[str, Query(min_length=1, max_length=500, description="a camera topic")],
    t: Annotated[
        float, Query(ge=0, le=10_000_000, description="seconds from the first action message")
    ] = 0.0,
    width: Annotated[int, Query(ge=32, le=1280, description="at most this many pixels wide")] = 320,
) -> Response:
    """`Winnow-Frame-Time` says which frame it is (seconds on the same axis), so a viewer can
    mark it. Thumbnails are cached in the blob store."""
    f = frames.frame(rt, episode, topic, t, width)
    return Response(
        f.jpeg,
        media_type="image/jpeg",
        headers={
            "Winnow-Frame-Time": f"{f.t_s:.6f}",
            "Winnow-Frame-Log-Time": str(f.frame_ns),
            "Cache-Control": "private, max-age=3600",
        },
    )


@router.get(
    "/episodes/{episode_id}/mcap",
    summary="Download the stored MCAP (supports HTTP Range)",
    response_class=StreamingResponse,
    responses={206: {"description": "partial content"}},
)
def download(
    rt: RuntimeDep,
    _: Reader,
    episode: EpisodeDep,
    range: Annotated[str | None, Header()] = None,
) -> StreamingResponse:
    return blob_response(
        rt.blobs, episode.sha256, episode.size_bytes, range, filename=f"{episode.id}.mcap"
    )


@router.patch(
    "/episodes/{episode_id}",
    response_model=EpisodeOut,
    summary="Change an episode's labels (dataset, task, success, embodiment, robot, operator)",
)
def patch_episode(
    rt: RuntimeDep, key: Reviewer, judge: JudgeDep, episode_id: str, body: EpisodePatchIn
) -> EpisodeOut:
    """Each changed label is recorded with who, when, why and its previous value
    (`GET /episodes/{id}/edits`). A new dataset, task or success queues a rescore, so the
    episode is judged under the new dataset's mapping and policy; mixes see the change at once.
    """
    editing.patch(rt, episode_id, body.changes(), body.note, key.id)
    return service.one(rt, episode_id, judge)


@router.delete(
    "/episodes/{episode_id}",
    response_model=DeleteOut,
    summary="Delete an episode: its rows and, unless other rows use the bytes, its file",
)
def delete_episode(
    rt: RuntimeDep,
    key: Admin,
    episode_id: str,
    note: Annotated[str, Query(max_length=4000, description="why: kept in the audit trail")] = "",
) -> DeleteOut:
    """The deletion is recorded (with what the episode was) and stays readable at
    `GET /episodes/{id}/edits`; stored manifests keep their bytes and report it."""
    return editing.delete(rt, episode_id, note, key.id)


@router.get(
    "/episodes/{episode_id}/edits",
    response_model=list[EditOut],
    summary="Every change of the episode's labels, and its deletion, oldest first",
)
def edits(rt: RuntimeDep, _: Reader, episode_id: str) -> list[EditOut]:
    return editing.history(rt, episode_id)


@router.post(
    "/episodes/bulk",
    response_model=BulkOut,
    summary="Change the labels of every episode a filter selects (at most 10,000)",
)
def bulk_edit(rt: RuntimeDep, key: Reviewer, body: BulkEditIn) -> BulkOut:
    """One transaction: all the matched episodes change, or none. `dry_run` answers which
    would change."""
    return editing.bulk(
        rt, body.filter, body.set.changes(), body.note, key.id, dry_run=body.dry_run
    )


@router.post(
    "/episodes/bulk-review",
    response_model=BulkOut,
    summary="Record one verdict for every episode a filter selects (at most 10,000)",
)
def bulk_review(rt: RuntimeDep, key: Reviewer, body: BulkReviewIn) -> BulkOut:
    """Episodes whose latest verdict is already this one are left alone (no new row)."""
    return editing.bulk_review(
        rt, body.filter, body.verdict, body.note, key.id, dry_run=body.dry_run
    )

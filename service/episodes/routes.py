"""Episode endpoints: thin — parse, authorise, call the service, shape the response."""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel, Field
from sqlalchemy import select

from service.api.deps import Authenticated, MetricsDep, Reader, RuntimeDep, Uploader
from service.auth import keys
from service.datasets.repository import get_config, mapping_of
from service.datasets.statistics import flag_condition, judgements
from service.db.engine import reading
from service.db.models import Episode
from service.episodes import repository, series
from service.episodes.flags import BUILTIN_REASONS, flags_for_page
from service.episodes.ranges import parse_range
from service.episodes.schemas import (
    ActionDimOut,
    EpisodeOut,
    EpisodePage,
    SeriesOut,
    StreamSeriesOut,
    UploadOut,
)
from service.errors import (
    BadRequest,
    Forbidden,
    NotFound,
    Unprocessable,
    UnsupportedMediaType,
    WinnowError,
)
from service.ingest.metadata import parse_success
from service.ingest.upload import SHA256_HEADER, UploadRequest, receive
from service.mcapio.decode import DecodeError, decode_episode
from service.mcapio.reader import Limits
from service.scoring import moments
from service.storage.blobs import is_sha256

router = APIRouter(tags=["episodes"])

_FORM_TYPES = ("multipart/form-data", "application/x-www-form-urlencoded", "application/json")


def _csv(value: str | None) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()] if value else []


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
    dataset: str | None = None,
    task: str | None = None,
    embodiment: str | None = None,
    success: str | None = None,
    robot_id: str | None = None,
    operator: str | None = None,
    idempotency_key: Annotated[str | None, Header(max_length=200)] = None,
    x_content_sha256: Annotated[
        str | None, Header(description="hex sha256 of the body; a mismatch stores nothing")
    ] = None,
) -> JSONResponse:
    content_type = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    try:
        if content_type in _FORM_TYPES:
            raise UnsupportedMediaType(
                f"send the MCAP file as the raw body (application/octet-stream), not {content_type}"
            )
        sha = x_content_sha256.strip().lower() if x_content_sha256 else None
        if sha is not None and not is_sha256(sha):
            raise BadRequest(f"{SHA256_HEADER} must be 64 hex characters")
        parse_success(success)
        length = request.headers.get("content-length")
        req = UploadRequest(
            api_key_id=key.id,
            content_length=int(length) if length and length.isdigit() else None,
            client_sha256=sha,
            idempotency_key=idempotency_key or None,
            overrides={
                "dataset": dataset,
                "task": task,
                "embodiment": embodiment,
                "success": success,
                "robot_id": robot_id,
                "operator": operator,
            },
        )
        result = await receive(rt, request.stream(), req)
    except WinnowError:
        m.uploads.labels("rejected").inc()
        raise
    m.uploads.labels("accepted" if result.created else "duplicate").inc()
    if result.created:
        m.upload_bytes.inc(result.episode.size_bytes)
    body = UploadOut(**EpisodeOut.of(result.episode).model_dump(), duplicate=not result.created)
    return JSONResponse(
        body.model_dump(mode="json"),
        status_code=202 if result.created else 200,
        headers={"Location": f"/episodes/{result.episode.id}"},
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
    if not hashes:
        return {}
    with reading(rt.factory) as s:
        rows = s.execute(select(Episode.sha256, Episode.id).where(Episode.sha256.in_(hashes)))
        return {sha: eid for sha, eid in rows}


@router.get("/episodes", response_model=EpisodePage, summary="List episodes, newest last")
def list_episodes(
    rt: RuntimeDep,
    _: Reader,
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
        dataset=_csv(dataset),
        status=_csv(status),
        embodiment=_csv(embodiment),
        robot_id=_csv(robot_id),
        task=task,
        success=None if success in (None, "unknown") else parse_success(success),
        success_unknown=success == "unknown",
        created_after=_aware(created_after),
        created_before=_aware(created_before),
        reviewed=reviewed,
        sha256=[h.lower() for h in _csv(sha256)],
    )
    reasons = _csv(reason)
    with reading(rt.factory) as s:
        if reasons:
            unknown = set(reasons) - BUILTIN_REASONS - repository.known_reasons(s)
            if unknown:
                raise Unprocessable(
                    f"unknown flag reason(s) {', '.join(sorted(unknown))}; known: "
                    f"{', '.join(sorted(BUILTIN_REASONS | repository.known_reasons(s)))}"
                )
        if reasons or flagged is not None:
            judged = judgements(s, f.dataset or None)
            f = dataclasses.replace(
                f, flags=flag_condition(reasons, judged), flagged=flagged is not False
            )
        try:
            rows = repository.list_page(s, f, after=cursor, limit=limit + 1, sort=sort)
        except ValueError as exc:
            raise BadRequest(str(exc)) from None
        page = [e for e, _v in rows[:limit]]
        ids = [e.id for e in page]
        metrics = repository.metrics_of(s, ids)
        flags = flags_for_page(s, page, repository.flags_of(s, ids), metrics)
        verdicts = repository.verdicts_of(s, ids)
    return EpisodePage(
        items=[EpisodeOut.of(e, metrics[e.id], flags[e.id], verdicts.get(e.id)) for e in page],
        next_cursor=(
            repository.encode_cursor(sort, *rows[limit - 1]) if len(rows) > limit else None
        ),
    )


def _aware(t: dt.datetime | None) -> dt.datetime | None:
    if t is not None and t.tzinfo is None:
        return t.replace(tzinfo=dt.UTC)
    return t


def _get(rt: RuntimeDep, episode_id: str) -> Episode:
    with reading(rt.factory) as s:
        episode = s.get(Episode, episode_id)
    if episode is None:
        raise NotFound(f"no episode {episode_id!r}")
    return episode


@router.get("/episodes/{episode_id}", response_model=EpisodeOut, summary="One episode")
def get_episode(rt: RuntimeDep, _: Reader, episode_id: str) -> EpisodeOut:
    episode = _get(rt, episode_id)
    with reading(rt.factory) as s:
        metrics = repository.metrics_of(s, [episode.id])
        flags = flags_for_page(s, [episode], repository.flags_of(s, [episode.id]), metrics)
        vectors = repository.vectors_of(s, episode.id)
        verdict = repository.verdicts_of(s, [episode.id]).get(episode.id)
    out = EpisodeOut.of(episode, metrics[episode.id], flags[episode.id], verdict)
    return detail(out, vectors)


def detail(out: EpisodeOut, vectors: dict[str, Any]) -> EpisodeOut:
    """Add the per-dimension and position views that only the single-episode read carries."""
    dims = None
    if moments.NAME in vectors:
        dims = moments.DimMoments.decode(vectors[moments.NAME])
    elif moments.LEGACY_NAME in vectors and vectors[moments.LEGACY_NAME].size > 1:
        dims = moments.DimMoments.from_legacy(vectors[moments.LEGACY_NAME])
    if dims is not None:
        util = vectors.get("action_utilisation")
        names = (out.decoding or {}).get("action", {}).get("names") or []
        std = dims.std
        out.actions = [
            ActionDimOut(
                dim=i,
                name=str(names[i]) if i < len(names) else f"[{i}]",
                min=_num(dims.min[i]),
                max=_num(dims.max[i]),
                mean=_num(dims.mean[i]),
                std=_num(std[i]),
                utilisation=_num(util[i]) if util is not None and i < util.size else None,
            )
            for i in range(dims.dims)
        ]
    steps = {
        role: [int(v) for v in vectors[f"{role}_nonfinite_steps"]]
        for role in ("action", "observation")
        if f"{role}_nonfinite_steps" in vectors
    }
    out.nonfinite_steps = steps
    start, end = out.metrics.get("keep_start"), out.metrics.get("keep_end")
    if start is not None and end is not None and start.value is not None and end.value is not None:
        out.keep_range = [start.value, end.value]
    return out


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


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
    episode = _get(rt, episode_id)
    with reading(rt.factory) as s:
        mapping = mapping_of(get_config(s, episode.dataset))
    limits = Limits(rt.settings.max_chunk_bytes, rt.settings.max_record_bytes)
    try:
        with rt.blobs.local_file(episode.sha256) as path:
            decoded = decode_episode(path, mapping, limits)
    except DecodeError as exc:
        raise Unprocessable(f"episode {episode_id} cannot be decoded: {exc}") from None
    streams = {
        role: StreamSeriesOut(
            topic=st.topic,
            names=list(st.names),
            **dataclasses.asdict(
                series.series(st.log_time_ns, st.values, points, actions=role == "action")
            ),
        )
        for role, st in decoded.streams.items()
    }
    return SeriesOut(episode_id=episode.id, streams=streams, missing=decoded.missing)


@router.get(
    "/episodes/{episode_id}/mcap",
    summary="Download the stored MCAP (supports HTTP Range)",
    response_class=StreamingResponse,
    responses={206: {"description": "partial content"}},
)
def download(
    rt: RuntimeDep, _: Reader, episode_id: str, range: Annotated[str | None, Header()] = None
) -> StreamingResponse:
    episode = _get(rt, episode_id)
    size = episode.size_bytes
    span = parse_range(range, size)
    start, end = span if span is not None else (0, size)
    headers = {
        "Accept-Ranges": "bytes",
        "Content-Length": str(end - start),
        "ETag": f'"{episode.sha256}"',
        "Content-Disposition": f'attachment; filename="{episode.id}.mcap"',
    }
    if span is not None:
        headers["Content-Range"] = f"bytes {start}-{end - 1}/{size}"
    return StreamingResponse(
        rt.blobs.read_range(episode.sha256, start, end),
        status_code=206 if span is not None else 200,
        media_type="application/octet-stream",
        headers=headers,
    )

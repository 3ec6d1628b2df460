"""Mixing endpoints: `GET /mix`, `GET /mix/weights`, `POST /mixes`, `GET /mixes/{id}`."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import Response, StreamingResponse

from service.api.deps import Reader, RuntimeDep
from service.api.params import csv
from service.errors import Unprocessable
from service.mixing import service
from service.mixing.cache import ResponseCache
from service.mixing.eligibility import Filters
from service.mixing.index import EligibilityIndex
from service.mixing.schemas import MixChangesOut, MixQuery, WeightTableOut, temperature

router = APIRouter(tags=["mixing"])
MixDep = Annotated[MixQuery, Depends()]


def _state(request: Request) -> tuple[EligibilityIndex, ResponseCache]:
    return request.app.state.mix_index, request.app.state.mix_cache


@router.get("/mix", summary="A reproducible, temperature-weighted sample manifest")
def get_mix(
    request: Request,
    rt: RuntimeDep,
    _: Reader,
    q: MixDep,
    format: Annotated[
        Literal["json", "ndjson", "columnar"],
        Query(
            description="ndjson: streamed, the head then one entry per line; columnar: the "
            "head as JSON then fixed-width entry arrays (docs/mixing.md), what the Python "
            "client reads"
        ),
    ] = "json",
    export: Annotated[bool, Query(description="add octo/lerobot-shaped weights")] = False,
    urls: Annotated[
        Literal["api", "presigned"],
        Query(
            description="presigned: each entry's mcap_url downloads straight from the S3 store "
            "(expiring; not for stored manifests; json and ndjson only)"
        ),
    ] = "api",
) -> Response:
    index, cache = _state(request)
    body = service.serve(rt, index, cache, q, format, export, urls)
    media = service.MEDIA[format]
    if isinstance(body, bytes):
        return Response(body, media_type=media)
    return StreamingResponse(body, media_type=media)


@router.get(
    "/mix/weights",
    response_model=WeightTableOut,
    summary="Dataset weights across temperatures, without sampling",
)
def get_weights(
    request: Request,
    rt: RuntimeDep,
    _: Reader,
    temperatures: Annotated[str, Query(alias="T", description="comma-separated")] = "0.1,0.5,1,2,5",
    datasets: Annotated[str | None, Query(description="comma-separated")] = None,
    tolerate: Annotated[str | None, Query(description="flag reasons that do not exclude")] = None,
    size_by: Literal["episodes", "steps"] = "episodes",
) -> WeightTableOut:
    temps = [temperature("T", t) for t in csv(temperatures)]
    if not temps or any(t is None for t in temps):
        raise Unprocessable("T must list temperatures >= 0, e.g. T=0.1,0.5,1,2,5")
    if len(temps) > 100:
        raise Unprocessable("T lists at most 100 temperatures")
    filters = Filters(datasets=csv(datasets, "datasets"), tolerate=frozenset(csv(tolerate)))
    index, _cache = _state(request)
    table = service.weight_table(rt, index, [t for t in temps if t is not None], filters, size_by)
    return WeightTableOut.model_validate(table)


@router.post("/mixes", status_code=201, summary="Build and store a manifest")
def post_mix(
    request: Request,
    rt: RuntimeDep,
    key: Reader,
    q: MixDep,
    urls: Annotated[
        Literal["api"], Query(description="stored manifests always carry stable API URLs")
    ] = "api",
) -> Response:
    index, _cache = _state(request)
    mix_id, data = service.store(rt, index, q, key.id)
    return Response(
        data,
        status_code=201,
        media_type="application/json",
        headers={"Location": f"/mixes/{mix_id}"},
    )


@router.get(
    "/mixes/{mix_id}",
    summary="A stored manifest, byte-identical on every fetch",
    responses={
        200: {
            "headers": {
                "Winnow-Deleted-Episodes": {
                    "description": "how many of its episodes were deleted since it was stored",
                    "schema": {"type": "integer"},
                }
            }
        }
    },
)
def get_stored(rt: RuntimeDep, _: Reader, mix_id: str) -> Response:
    """The bytes never change; what happened to its episodes since is in the
    `Winnow-Deleted-Episodes` header and, in full, at `GET /mixes/{id}/changes`."""
    data, deleted = service.stored(rt, mix_id)
    headers = {"Winnow-Deleted-Episodes": str(deleted)}
    if deleted:  # which ones, and what else changed since: one request away
        headers["Link"] = f'</mixes/{mix_id}/changes>; rel="changes"'
    return Response(data, media_type="application/json", headers=headers)


@router.get(
    "/mixes/{mix_id}/changes",
    response_model=MixChangesOut,
    summary="Its episodes deleted or edited since it was stored, with the labels it saw",
)
def get_changes(
    rt: RuntimeDep,
    _: Reader,
    mix_id: str,
    limit: Annotated[int, Query(ge=1, le=10_000, description="edited episodes to list")] = 1000,
) -> MixChangesOut:
    return MixChangesOut.model_validate(service.changes(rt, mix_id, limit))


@router.get(
    "/mixes/{mix_id}/overlap",
    summary="Episodes of this stored manifest also in another: the same, or near-duplicates",
)
def get_overlap(
    rt: RuntimeDep,
    _: Reader,
    mix_id: str,
    with_: Annotated[str, Query(alias="with", min_length=1, max_length=64)],
    limit: Annotated[int, Query(ge=1, le=100_000, description="pairs to list")] = 1000,
) -> dict[str, Any]:
    """A train/validation leakage check: `leaks` counts this manifest's episodes that are in
    the other one or have a near-duplicate twin there (docs/scoring.md, near-duplicates)."""
    return service.overlap(rt, mix_id, with_, limit)

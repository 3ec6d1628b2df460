"""Mixing endpoints: `GET /mix`, `GET /mix/weights`, `POST /mixes`, `GET /mixes/{id}`."""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Iterator
from typing import Annotated, Any, Literal

import zstandard
from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import Response, StreamingResponse
from sqlalchemy.orm import Session

from service.api.deps import Reader, RuntimeDep
from service.api.params import aware, csv
from service.datasets.repository import get_config, mapping_of
from service.datasets.statistics import dimension_names
from service.db.engine import reading, transaction
from service.db.models import Mix
from service.errors import NotFound, Unprocessable
from service.mixing import formats, manifest, normalise
from service.mixing.cache import ResponseCache
from service.mixing.eligibility import Filters, pools
from service.mixing.index import EligibilityIndex, Snapshot

router = APIRouter(tags=["mixing"])


def _float(name: str, value: str | None) -> float | None:
    """A temperature: a number >= 0, or inf (uniform). NaN and negatives are a 422."""
    if value is None or value.strip() == "":
        return None
    try:
        number = float(value)
    except ValueError:
        raise Unprocessable(f"{name} must be a number >= 0 or inf, got {value!r}") from None
    if math.isnan(number) or number < 0:
        raise Unprocessable(f"{name} must be a number >= 0 or inf, got {value!r}")
    return number


class MixQuery:
    """The query parameters of a mix, shared by GET /mix and POST /mixes."""

    def __init__(
        self,
        strategy: Literal[
            "uniform", "proportional", "temperature", "task-balanced", "quality-weighted"
        ] = "temperature",
        T: Annotated[
            str | None, Query(description="temperature; p ∝ n^(1/T); inf: uniform")
        ] = None,
        alpha: Annotated[
            float | None,
            Query(description="exponent instead of T (1/T); finite", allow_inf_nan=False),
        ] = None,
        n: Annotated[int, Query(ge=1, le=10_000_000)] = 1000,
        seed: Annotated[int, Query(ge=0, le=2**63 - 1)] = 0,
        datasets: Annotated[str | None, Query(description="comma-separated")] = None,
        embodiments: Annotated[str | None, Query(description="comma-separated")] = None,
        tasks: Annotated[str | None, Query(description="comma-separated")] = None,
        created_after: dt.datetime | None = None,
        created_before: dt.datetime | None = None,
        tolerate: Annotated[
            str | None, Query(description="flag reasons that do not exclude")
        ] = None,
        exclude: Annotated[
            str | None, Query(description="only these flag reasons exclude (default: all)")
        ] = None,
        keep_failed_fraction: Annotated[
            float | None, Query(ge=0, le=1, allow_inf_nan=False)
        ] = None,
        size_by: Literal["episodes", "steps"] = "episodes",
        max_epochs: Annotated[float | None, Query(gt=0, allow_inf_nan=False)] = None,
        allocation: Literal["exact", "multinomial"] = "exact",
        replacement: bool = False,
        trim: Annotated[bool, Query(description="add keep ranges without idle head/tail")] = False,
        stats: Annotated[
            bool, Query(description="per-dataset normalisation statistics of the chosen episodes")
        ] = True,
    ) -> None:
        temperature = _float("T", T)
        if temperature is not None and alpha is not None:
            raise Unprocessable("give T or alpha, not both")
        if strategy != "temperature" and (temperature is not None or alpha is not None):
            raise Unprocessable(f"T and alpha apply to strategy=temperature, not {strategy}")
        self.params = manifest.MixParams(
            strategy=strategy,
            T=temperature,
            alpha=alpha,
            n=n,
            seed=seed,
            size_by=size_by,
            max_epochs=max_epochs,
            allocation=allocation,
            replacement=replacement,
            trim=trim,
            stats=stats,
        )
        self.filters = Filters(
            datasets=csv(datasets, "datasets"),
            embodiments=csv(embodiments, "embodiments"),
            tasks=csv(tasks, "tasks"),
            created_after=aware(created_after),
            created_before=aware(created_before),
            tolerate=frozenset(csv(tolerate)),
            exclude_only=frozenset(csv(exclude, "exclude")) if exclude is not None else None,
            keep_failed_fraction=keep_failed_fraction,
            quality=strategy == "quality-weighted",
            trim=trim,
        )


MixDep = Annotated[MixQuery, Depends()]


def _state(request: Request) -> tuple[EligibilityIndex, ResponseCache]:
    return request.app.state.mix_index, request.app.state.mix_cache


MAX_WHOLE = 1_000_000  # entries: above this a manifest only streams (ndjson, columnar)


class Built:
    """A planned manifest: its head, plan and the tables its entry columns index."""

    def __init__(self, session: Session, snap: Snapshot, q: MixQuery, export: bool) -> None:
        try:
            pl, eligible = manifest.plan(pools(session, snap, q.filters), q.params)
        except ValueError as exc:
            raise Unprocessable(str(exc)) from None
        # Each dataset's topic mapping and dimension names, so a trainer decodes exactly the
        # vectors that were scored (winnow_client.ManifestDataset reads them).
        pl.head["mappings"] = mappings(session, [pool.dataset for pool in eligible])
        if q.params.stats:
            names = {d: m["action"]["names"] for d, m in pl.head["mappings"].items()}
            pl.head["normalization"] = normalise.for_plan(session, pl, eligible, names)
        if export:
            pl.head["exports"] = manifest.exports(pl, eligible, pl.head)
        self.head = pl.head
        self.pl = pl
        self.pools = eligible
        self.n = int(pl.pool_index.size)
        self.datasets = [pool.dataset for pool in eligible]
        self.tasks = manifest.task_table(eligible)
        trim = any(pool.keep is not None for pool in eligible)
        self.names = [*manifest.ENTRY_COLUMNS, *(("keep",) if trim else ())]

    def cols(
        self, lo: int = 0, hi: int | None = None, names: list[str] | None = None
    ) -> dict[str, Any]:
        pl = self.pl if lo == 0 and hi is None else self.pl.slice(lo, self.n if hi is None else hi)
        return manifest.columns(pl, self.pools, self.tasks, names)

    def json(self) -> bytes:
        return formats.to_json(self.head, self.cols(), self.datasets, self.tasks, manifest.MCAP_URL)

    def ndjson(self) -> Iterator[bytes]:
        chunks = (self.cols(lo, lo + formats.CHUNK) for lo in range(0, self.n, formats.CHUNK))
        return formats.to_ndjson(self.head, chunks, self.datasets, self.tasks, manifest.MCAP_URL)

    def columnar(self) -> Iterator[bytes]:
        if self.n <= MAX_WHOLE:  # one pass over the plan for all columns
            whole = self.cols()

            def column(name: str, lo: int, hi: int) -> Any:
                return whole[name][lo:hi]
        else:  # one column of one chunk at a time: memory stays a chunk

            def column(name: str, lo: int, hi: int) -> Any:
                return self.cols(lo, hi, [name])[name]

        return formats.to_columnar(
            self.head,
            self.n,
            self.names,
            column,
            self.datasets,
            self.tasks,
            manifest.MCAP_URL,
        )


def mappings(session: Session, datasets: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in datasets:
        cfg = get_config(session, name)
        names = dimension_names(session, name)
        out[name] = {
            role: {"topic": m.topic, "field": m.field, "names": names.get(role, [])}
            for role, m in mapping_of(cfg).items()
        }
    return out


def _whole_only(n: int, what: str) -> None:
    if n > MAX_WHOLE:
        raise Unprocessable(
            f"{what} is limited to n <= {MAX_WHOLE:,}; for {n:,} entries use format=ndjson or "
            "format=columnar, which stream"
        )


def _json(body: dict[str, Any]) -> bytes:
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


MEDIA = {
    "json": "application/json",
    "ndjson": "application/x-ndjson",
    "columnar": formats.COLUMNAR_TYPE,
}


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
    if urls == "presigned" and format == "columnar":
        raise Unprocessable(
            "urls=presigned gives each entry its own URL: use format=json or ndjson"
        )
    if format == "json":
        _whole_only(q.params.n, "format=json")
    if export:
        _whole_only(q.params.n, "export=true")
    if urls == "presigned":
        _whole_only(q.params.n, "urls=presigned")
    index, cache = _state(request)
    with reading(rt.factory) as s:
        snap = index.snapshot(s)
        key = ("mix", q.params, q.filters, format, export, snap.generation)
        if urls == "api" and format != "ndjson":
            hit = cache.get(key)
            if hit is not None:
                return Response(hit, media_type=MEDIA[format])
        built = Built(s, snap, q, export)
    if urls == "presigned":
        body = json.loads(built.json())
        _presign(rt, body)
        if format == "ndjson":
            head = {k: v for k, v in body.items() if k != "entries"}
            lines = [_json(head)] + [_json(e) for e in body["entries"]]
            return Response(b"\n".join(lines) + b"\n", media_type=MEDIA["ndjson"])
        return Response(_json(body), media_type=MEDIA["json"])
    if format == "ndjson":
        return StreamingResponse(built.ndjson(), media_type=MEDIA["ndjson"])
    if format == "columnar" and built.n > MAX_WHOLE:
        return StreamingResponse(built.columnar(), media_type=MEDIA["columnar"])
    data = b"".join(built.columnar()) if format == "columnar" else built.json()
    cache.put(key, data)
    return Response(data, media_type=MEDIA[format])


def _presign(rt: Any, body: dict[str, Any]) -> None:
    """Swap each entry's API URL for a presigned store URL (one signature per distinct blob)."""
    expires = rt.settings.presign_seconds
    signed: dict[str, str] = {}
    for entry in body["entries"]:
        sha = entry["sha256"]
        if sha not in signed:
            url = rt.blobs.presign(sha, expires)
            if url is None:
                raise Unprocessable(
                    "urls=presigned needs an S3 blob store (WINNOW_BLOB_URL=s3://...); "
                    "this one serves files through the API"
                )
            signed[sha] = url
        entry["mcap_url"] = signed[sha]
    at = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=expires)
    body["urls"] = {"kind": "presigned", "expires_at": at.isoformat()}


@router.get("/mix/weights", summary="Dataset weights across temperatures, without sampling")
def get_weights(
    request: Request,
    rt: RuntimeDep,
    _: Reader,
    temperatures: Annotated[str, Query(alias="T", description="comma-separated")] = "0.1,0.5,1,2,5",
    datasets: Annotated[str | None, Query(description="comma-separated")] = None,
    tolerate: Annotated[str | None, Query(description="flag reasons that do not exclude")] = None,
    size_by: Literal["episodes", "steps"] = "episodes",
) -> dict[str, Any]:
    temps = [_float("T", t) for t in csv(temperatures)]
    if not temps or any(t is None for t in temps):
        raise Unprocessable("T must list temperatures >= 0, e.g. T=0.1,0.5,1,2,5")
    if len(temps) > 100:
        raise Unprocessable("T lists at most 100 temperatures")
    filters = Filters(datasets=csv(datasets, "datasets"), tolerate=frozenset(csv(tolerate)))
    index, _cache = _state(request)
    with reading(rt.factory) as s:
        eligible = pools(s, index.snapshot(s), filters)
    return manifest.weight_table(eligible, [t for t in temps if t is not None], size_by)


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
    _whole_only(q.params.n, "a stored manifest")
    index, _cache = _state(request)
    with reading(rt.factory) as s:
        built = Built(s, index.snapshot(s), q, export=False)
    data = built.json()
    body = built.head
    with transaction(rt.factory) as s:
        if s.get(Mix, body["id"]) is None:
            s.add(
                Mix(
                    id=body["id"],
                    params=body["params"],
                    n=body["n"],
                    body=zstandard.ZstdCompressor().compress(data),
                    created_by=key.id,
                )
            )
        else:  # same parameters and eligible set: the stored bytes are the answer
            data = zstandard.ZstdDecompressor().decompress(s.get(Mix, body["id"]).body)  # type: ignore[union-attr]
    return Response(
        data,
        status_code=201,
        media_type="application/json",
        headers={"Location": f"/mixes/{body['id']}"},
    )


@router.get("/mixes/{mix_id}", summary="A stored manifest, byte-identical on every fetch")
def get_stored(rt: RuntimeDep, _: Reader, mix_id: str) -> Response:
    with reading(rt.factory) as s:
        row = s.get(Mix, mix_id)
        if row is None:
            raise NotFound(f"no stored mix {mix_id!r}")
        data = zstandard.ZstdDecompressor().decompress(row.body)
    return Response(data, media_type="application/json")

"""Building, serving and storing manifests: the orchestration between the eligibility index,
the pure planner (manifest.py), the formats, the response cache and the stored manifests.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
from collections.abc import Iterator
from typing import Any, Literal

import zstandard
from sqlalchemy.orm import Session

from service.datasets.repository import get_config, mapping_of
from service.datasets.statistics import dimension_names
from service.db.engine import reading, transaction
from service.episodes import audit
from service.errors import NotFound, Unprocessable
from service.mcapio.values import DEFAULT_FILL
from service.mixing import formats, manifest, normalise, repository
from service.mixing.cache import ResponseCache
from service.mixing.eligibility import Filters, pools
from service.mixing.index import EligibilityIndex, Snapshot
from service.mixing.memo import memo
from service.mixing.schemas import MixQuery
from service.runtime import Runtime
from service.weightsets import repository as weight_sets

Format = Literal["json", "ndjson", "columnar"]
MEDIA = {
    "json": "application/json",
    "ndjson": "application/x-ndjson",
    "columnar": formats.COLUMNAR_TYPE,
}


def mappings(session: Session, snap: Snapshot, datasets: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in datasets:
        cfg = get_config(session, name)
        seg = snap.segments.get(name)
        # The names come from the latest scored episode: a query that can scan the dataset,
        # so it is kept with the segment (a rescore changes the segment, and the names).
        names = (
            dimension_names(session, name)
            if seg is None
            else memo(seg, ("dimension_names",), lambda name=name: dimension_names(session, name))  # type: ignore[misc]
        )
        out[name] = {
            role: {
                "topic": m.topic,
                "field": m.field,
                "names": names.get(role, []),
                "join": [
                    {"topic": j.topic, "field": j.field, "fill": j.fill or DEFAULT_FILL[role]}
                    for j in m.join
                ],
                "drop": list(m.drop),
                "clock": m.clock or "log_time",
            }
            for role, m in mapping_of(cfg).items()
        }
    return out


MAX_WHOLE = 1_000_000  # entries: above this a manifest only streams (ndjson, columnar)


@dataclasses.dataclass(frozen=True)
class Resolved:
    """A query with its weight set looked up: the parameters name the set's version."""

    params: manifest.MixParams
    filters: Filters
    weights: dict[str, float] | None = None


def resolve(session: Session, q: MixQuery) -> Resolved:
    if q.params.strategy != "weights":
        return Resolved(q.params, q.filters)
    name, version = q.params.weight_set, q.params.weight_set_version
    assert name is not None
    row = weight_sets.get(session, name, version)
    if row is None:
        which = f" version {version}" if version is not None else ""
        raise NotFound(f"no weight set {name!r}{which}")
    if q.group_by is not None and q.group_by != row.group_by:
        raise Unprocessable(
            f"weight set {name!r} is over {row.group_by}, not group_by={q.group_by}"
        )
    params = dataclasses.replace(q.params, group_by=row.group_by, weight_set_version=row.version)
    filters = dataclasses.replace(q.filters, group_by=row.group_by)
    return Resolved(params, filters, {k: float(w) for k, w in row.weights.items()})


class Built:
    """A planned manifest: its head, plan and the tables its entry columns index."""

    def __init__(
        self,
        session: Session,
        snap: Snapshot,
        q: MixQuery,
        export: bool,
        resolved: Resolved | None = None,
    ) -> None:
        r = resolved or resolve(session, q)
        try:
            pl, eligible = manifest.plan(pools(session, snap, r.filters), r.params, r.weights)
        except ValueError as exc:
            raise Unprocessable(str(exc)) from None
        # The labels it saw: edits after this revision are what GET /mixes/{id}/changes lists.
        revision = audit.revision(session, [pool.dataset for pool in eligible])
        if revision:
            pl.head["id"] = manifest.manifest_id(eligible, r.params, revision)
        pl.head["label_revision"] = revision
        # Each dataset's topic mapping and dimension names, so a trainer decodes exactly the
        # vectors that were scored (winnow_client.ManifestDataset reads them).
        pl.head["mappings"] = mappings(session, snap, [pool.dataset for pool in eligible])
        if r.params.stats:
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


def _presign(rt: Runtime, body: dict[str, Any]) -> None:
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


def check_size(q: MixQuery, fmt: Format, export: bool, urls: str) -> None:
    """Refuse, before any work, what only streams or cannot be combined."""
    if urls == "presigned" and fmt == "columnar":
        raise Unprocessable(
            "urls=presigned gives each entry its own URL: use format=json or ndjson"
        )
    if fmt == "json":
        _whole_only(q.params.n, "format=json")
    if export:
        _whole_only(q.params.n, "export=true")
    if urls == "presigned":
        _whole_only(q.params.n, "urls=presigned")


def serve(
    rt: Runtime,
    index: EligibilityIndex,
    cache: ResponseCache,
    q: MixQuery,
    fmt: Format,
    export: bool,
    urls: str,
) -> bytes | Iterator[bytes]:
    """The manifest's bytes (from the cache when the eligible set has not changed), or an
    iterator of chunks for what streams (ndjson, and columnar above MAX_WHOLE)."""
    check_size(q, fmt, export, urls)
    with reading(rt.factory) as s:
        snap = index.snapshot(s)
        r = resolve(s, q)  # a weight set's latest version may move without the generation
        key = ("mix", r.params, r.filters, fmt, export, snap.generation)
        if urls == "api" and fmt != "ndjson":
            hit = cache.get(key)
            if hit is not None:
                return hit
        built = Built(s, snap, q, export, r)
    if urls == "presigned":
        body = json.loads(built.json())
        _presign(rt, body)
        if fmt == "ndjson":
            head = {k: v for k, v in body.items() if k != "entries"}
            lines = [_json(head)] + [_json(e) for e in body["entries"]]
            return b"\n".join(lines) + b"\n"
        return _json(body)
    if fmt == "ndjson":
        return built.ndjson()
    if fmt == "columnar" and built.n > MAX_WHOLE:
        return built.columnar()
    data = b"".join(built.columnar()) if fmt == "columnar" else built.json()
    cache.put(key, data)
    return data


def weight_table(
    rt: Runtime, index: EligibilityIndex, temps: list[float], filters: Filters, size_by: str
) -> dict[str, Any]:
    with reading(rt.factory) as s:
        eligible = pools(s, index.snapshot(s), filters)
    return manifest.weight_table(eligible, temps, size_by)


def store(rt: Runtime, index: EligibilityIndex, q: MixQuery, key_id: str) -> tuple[str, bytes]:
    """(id, bytes) of the stored manifest: built now, or the one stored for the same
    parameters and eligible set, whose bytes are the answer."""
    _whole_only(q.params.n, "a stored manifest")
    with reading(rt.factory) as s:
        built = Built(s, index.snapshot(s), q, export=False)
    data = built.json()
    body = built.head
    with transaction(rt.factory) as s:
        earlier = repository.stored(s, body["id"])
        if earlier is None:
            repository.add(
                s,
                body["id"],
                body["params"],
                body["n"],
                zstandard.ZstdCompressor().compress(data),
                key_id,
                audit.revision(s),
            )
        else:
            data = zstandard.ZstdDecompressor().decompress(earlier.body)
    return body["id"], data


def stored(rt: Runtime, mix_id: str) -> tuple[bytes, int]:
    """The stored bytes, and how many of its episodes were deleted since it was stored."""
    with reading(rt.factory) as s:
        row = repository.stored(s, mix_id)
        if row is None:
            raise NotFound(f"no stored mix {mix_id!r}")
        deleted = audit.deleted_after(s, row.edit_seq)
    data = zstandard.ZstdDecompressor().decompress(row.body)
    if not deleted:  # the common case: nothing to compare, nothing to parse
        return data, 0
    return data, len(deleted & _episode_ids(data))


def changes(rt: Runtime, mix_id: str, limit: int) -> dict[str, Any]:
    """What happened to a stored manifest's episodes since it was stored: the ones deleted,
    and per edited episode its changes and the labels the manifest saw."""
    with reading(rt.factory) as s:
        row = repository.stored(s, mix_id)
        if row is None:
            raise NotFound(f"no stored mix {mix_id!r}")
        later = audit.after(s, row.edit_seq)
        now = audit.revision(s)
        current = repository.labels_of(s, sorted({e.episode_id for e in later}))
    ids = _episode_ids(zstandard.ZstdDecompressor().decompress(row.body)) if later else set()
    mine = [e for e in later if e.episode_id in ids]
    deleted = sorted({e.episode_id for e in mine if e.field == audit.DELETED})
    by_episode: dict[str, list[Any]] = {}
    for e in mine:
        if e.field != audit.DELETED:
            by_episode.setdefault(e.episode_id, []).append(e)
    edited = []
    for episode_id in sorted(by_episode)[:limit]:
        rows = by_episode[episode_id]
        labels = current.get(episode_id) or _before_deletion(mine, episode_id)
        edited.append(
            {
                "episode_id": episode_id,
                "labels_then": audit.labels_at(labels, rows),
                "changes": [
                    {
                        "revision": e.id,
                        "field": e.field,
                        "previous": e.previous,
                        "value": e.value,
                        "editor": e.editor,
                        "note": e.note,
                        "at": e.created_at.isoformat(),
                    }
                    for e in rows
                ],
            }
        )
    return {
        "mix_id": mix_id,
        "stored_at_revision": row.edit_seq,
        "revision_now": now,
        "deleted": deleted,
        "edited": edited,
        "edited_total": len(by_episode),
        "truncated": len(by_episode) > limit,
    }


def _before_deletion(edits: list[Any], episode_id: str) -> dict[str, Any]:
    for e in edits:
        if e.episode_id == episode_id and e.field == audit.DELETED:
            return {k: e.previous.get(k) for k in audit.LABELS}
    return {}


def _episode_ids(manifest_json: bytes) -> set[str]:
    return {e["episode_id"] for e in json.loads(manifest_json)["entries"]}


def overlap(rt: Runtime, mix_id: str, other_id: str, limit: int) -> dict[str, Any]:
    """Which episodes of stored manifest `mix_id` are also in `other_id`: the same episode
    (the same bytes: sha256 is unique), or a near-duplicate by signature. A train/validation
    leakage check."""
    from service.episodes.neardup import cross_pairs

    with reading(rt.factory) as s:
        rows = [repository.stored(s, m) for m in (mix_id, other_id)]
        for m, row in zip((mix_id, other_id), rows, strict=True):
            if row is None:
                raise NotFound(f"no stored mix {m!r}")
        a, b = (
            sorted(_episode_ids(zstandard.ZstdDecompressor().decompress(r.body)))
            for r in rows
            if r is not None
        )
        same = sorted(set(a) & set(b))
        near = cross_pairs(s, a, b)
    return {
        "mix_id": mix_id,
        "with": other_id,
        "episodes": len(a),
        "other_episodes": len(b),
        "same": same[:limit],
        "same_total": len(same),
        "near": [
            {
                "episode_id": p.a,
                "twin": p.b,
                "trajectory_bits": p.trajectory_bits,
                "frame_bits": p.frame_bits,
            }
            for p in near[:limit]
        ],
        "near_total": len(near),
        "leaks": len(set(same) | {p.a for p in near}),
        "truncated": len(same) > limit or len(near) > limit,
    }

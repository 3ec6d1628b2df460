"""Every endpoint as data: what to send and how to read the answer. No I/O here, so the sync
and the async client share one implementation of the request logic (building, retries,
error mapping, parsing) and differ only in how they wait and send."""

from __future__ import annotations

import hashlib
import os
import random
import tarfile
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

import httpx

from winnow_client import columnar
from winnow_client.columnar import Manifest
from winnow_client.errors import error_for
from winnow_client.models import (
    BatchResult,
    BulkResult,
    DatasetSummary,
    Edit,
    Episode,
    EpisodePage,
    Review,
    Upload,
    WhoAmI,
)

T = TypeVar("T")
PIECE = 1 << 20
RETRY_STATUSES = frozenset({429, 500, 502, 503, 504})


@dataclass
class Op(Generic[T]):
    method: str
    path: str
    parse: Callable[[httpx.Response], T]
    params: dict[str, Any] = field(default_factory=dict)
    json: Any = None
    headers: dict[str, str] = field(default_factory=dict)
    body: Callable[[], bytes | Iterator[bytes]] | None = None  # called afresh on each try
    # Safe to send twice: GETs, and uploads (their Idempotency-Key makes a retry a no-op).
    idempotent: bool = True


@dataclass(frozen=True)
class Retry:
    """Exponential backoff with jitter, honouring Retry-After."""

    attempts: int = 5
    base_s: float = 0.25
    cap_s: float = 8.0

    def delay(self, attempt: int, response: httpx.Response | None) -> float:
        if response is not None and (after := response.headers.get("Retry-After")):
            try:
                return min(self.cap_s * 4, float(after))
            except ValueError:
                pass
        backoff: float = min(self.cap_s, self.base_s * 2.0**attempt)
        return backoff * random.uniform(0.5, 1.0)

    def should_retry(
        self,
        op: Op[Any],
        attempt: int,
        response: httpx.Response | None = None,
        error: Exception | None = None,
    ) -> bool:
        if attempt + 1 >= self.attempts:
            return False
        if error is not None:
            # Not connected: the request never left, so even a review may be sent again.
            unsent = isinstance(error, httpx.ConnectError | httpx.ConnectTimeout)
            return isinstance(error, httpx.TransportError) and (op.idempotent or unsent)
        assert response is not None
        return response.status_code in RETRY_STATUSES and (
            op.idempotent or response.status_code == 429
        )


def raise_for(response: httpx.Response) -> None:
    if response.is_success:
        return
    try:
        err = response.json()["error"]
        raise error_for(response.status_code, err["code"], err["message"], err.get("detail"))
    except (ValueError, KeyError, TypeError):
        raise error_for(response.status_code, "http_error", response.text[:500]) from None


def _json(response: httpx.Response) -> Any:
    raise_for(response)
    return response.json()


def _none(response: httpx.Response) -> None:
    raise_for(response)


def _text(response: httpx.Response) -> str:
    raise_for(response)
    return response.text


def _params(values: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in values.items():
        if v is None:
            continue
        if isinstance(v, bool):
            out[k] = "true" if v else "false"
        elif isinstance(v, list | tuple | set):
            out[k] = ",".join(str(x) for x in v)
        else:
            out[k] = v
    return out


MAGIC = b"\x89MCAP0\r\n"


@contextmanager
def atomic_file(target: Path, prefix: str = ".winnow-", suffix: str = "") -> Iterator[Any]:
    """A binary file that becomes `target` only once the block ends without an error:
    written beside it under a name of its own (two writers never mix), synced, then
    renamed; removed on an error."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=prefix, suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def looks_complete(path: Path) -> bool:
    """An MCAP file being written does not end with the magic yet."""
    try:
        size = path.stat().st_size
        if size < 2 * len(MAGIC):
            return False
        with open(path, "rb") as f:
            f.seek(size - len(MAGIC))
            return f.read() == MAGIC
    except OSError:
        return False


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while piece := f.read(PIECE):
            h.update(piece)
    return h.hexdigest()


def _file_pieces(path: Path) -> Callable[[], Iterator[bytes]]:
    def pieces() -> Iterator[bytes]:
        with open(path, "rb") as f:
            while piece := f.read(PIECE):
                yield piece

    return pieces


def next_page(op: Op[EpisodePage], page: EpisodePage) -> Op[EpisodePage] | None:
    """The request for the page after `page`, or None at the end."""
    if not page["next_cursor"]:
        return None
    return Op(op.method, op.path, op.parse, params={**op.params, "cursor": page["next_cursor"]})


# ---- episodes ----


def upload(source: Path | bytes, **metadata: str | bool | None) -> Op[Upload]:
    """One MCAP episode; the sha256 travels as checksum and as idempotency key."""
    if isinstance(source, bytes):
        data = source
        sha, size = hashlib.sha256(data).hexdigest(), len(data)
        body: Callable[[], bytes | Iterator[bytes]] = lambda: data  # noqa: E731
    else:
        sha, size = sha256_file(source), source.stat().st_size
        body = _file_pieces(source)
    return Op(
        "POST",
        "/episodes",
        _json,
        params=_params(metadata),
        headers={
            "Content-Type": "application/octet-stream",
            "Content-Length": str(size),
            "X-Content-SHA256": sha,
            "Idempotency-Key": sha,
        },
        body=body,
    )


def upload_batch(
    sources: Sequence[Path | tuple[str, bytes]], **metadata: str | bool | None
) -> Op[BatchResult]:
    """Many MCAP episodes in one request: a tar archive, written as it is sent (importers).
    Each file is judged alone; the answer's `items` follow `sources` in order. A file's name
    in the archive is its path (or the name given with its bytes)."""
    members = [_member(source) for source in sources]
    size = sum(len(head) + n + (-n % TAR_BLOCK) for head, n, _ in members) + 2 * TAR_BLOCK
    return Op(
        "POST",
        "/episodes/batch",
        _json,
        params=_params(metadata),
        headers={"Content-Type": "application/x-tar", "Content-Length": str(size)},
        body=lambda: _tar_pieces(members),
    )


TAR_BLOCK = 512
_Member = tuple[bytes, int, Callable[[], Iterator[bytes]]]


def _member(source: Path | tuple[str, bytes]) -> _Member:
    """A tar member's header (pax, so any name fits), its size and its bytes."""
    if isinstance(source, tuple):
        name, data = source
        size, mtime = len(data), 0.0

        def pieces() -> Iterator[bytes]:
            yield data
    else:
        stat = source.stat()
        name, size, mtime, pieces = str(source), stat.st_size, stat.st_mtime, _file_pieces(source)
    info = tarfile.TarInfo(name)
    info.size, info.mtime = size, int(mtime)
    return info.tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape"), size, pieces


def _tar_pieces(members: list[_Member]) -> Iterator[bytes]:
    for head, size, pieces in members:
        yield head
        sent = 0
        for piece in pieces():
            sent += len(piece)
            if sent > size:
                raise OSError("a file grew while it was sent; send it again")
            yield piece
        if sent != size:
            raise OSError("a file shrank while it was sent; send it again")
        yield bytes(-size % TAR_BLOCK)
    yield bytes(2 * TAR_BLOCK)  # the end of the archive


def known(sha256: list[str]) -> Op[dict[str, str]]:
    """Which of these file hashes the server already stores (sha256 → episode id); robot keys
    may ask."""
    return Op("POST", "/episodes/known", _json, json={"sha256": sha256})


def episode(episode_id: str) -> Op[Episode]:
    return Op("GET", f"/episodes/{episode_id}", _json)


def episodes_page(cursor: str | None = None, **filters: Any) -> Op[EpisodePage]:
    return Op("GET", "/episodes", _json, params=_params({**filters, "cursor": cursor}))


def series(episode_id: str, points: int = 1000) -> Op[dict[str, Any]]:
    return Op("GET", f"/episodes/{episode_id}/series", _json, params={"points": points})


def inspect(episode_id: str) -> Op[dict[str, Any]]:
    """A stored episode's topics, fields, metadata and a suggested dataset config."""
    return Op("GET", f"/episodes/{episode_id}/inspect", _json)


def review(episode_id: str, verdict: str, note: str = "") -> Op[Review]:
    return Op(
        "POST",
        f"/episodes/{episode_id}/review",
        _json,
        json={"verdict": verdict, "note": note},
        idempotent=False,
    )


def reviews(episode_id: str) -> Op[list[Review]]:
    return Op("GET", f"/episodes/{episode_id}/reviews", _json)


def edit(episode_id: str, note: str = "", **labels: Any) -> Op[Episode]:
    """Change labels (dataset, task, success, embodiment, robot_id, operator); recorded with
    who, when, why (`note`) and the previous value."""
    return Op(
        "PATCH",
        f"/episodes/{episode_id}",
        _json,
        json={**labels, "note": note},
        idempotent=False,
    )


def delete(episode_id: str, note: str = "") -> Op[dict[str, Any]]:
    return Op(
        "DELETE", f"/episodes/{episode_id}", _json, params=_params({"note": note}), idempotent=False
    )


def edits(episode_id: str) -> Op[list[Edit]]:
    return Op("GET", f"/episodes/{episode_id}/edits", _json)


def bulk_edit(
    where: dict[str, Any], labels: dict[str, Any], note: str = "", *, dry_run: bool = False
) -> Op[BulkResult]:
    body = {"filter": where, "set": labels, "note": note, "dry_run": dry_run}
    return Op("POST", "/episodes/bulk", _json, json=body, idempotent=False)


def bulk_review(
    where: dict[str, Any], verdict: str, note: str = "", *, dry_run: bool = False
) -> Op[BulkResult]:
    body = {"filter": where, "verdict": verdict, "note": note, "dry_run": dry_run}
    return Op("POST", "/episodes/bulk-review", _json, json=body, idempotent=False)


# ---- datasets, flags, curation ----


def datasets() -> Op[list[DatasetSummary]]:
    return Op("GET", "/datasets", _json)


def report(name: str) -> Op[dict[str, Any]]:
    return Op("GET", f"/datasets/{name}/report", _json)


def report_text(name: str) -> Op[str]:
    return Op("GET", f"/datasets/{name}/report", _text, params={"format": "text"})


def normalization(name: str) -> Op[dict[str, Any]]:
    return Op("GET", f"/datasets/{name}/normalization", _json)


def flags_summary() -> Op[dict[str, dict[str, int]]]:
    return Op("GET", "/flags/summary", _json)


def flag_reasons() -> Op[dict[str, str]]:
    return Op("GET", "/flags/reasons", _json)


def worst(name: str, fraction: float = 0.1, *, flag: bool = False) -> Op[dict[str, Any]]:
    return Op(
        "POST" if flag else "GET",
        f"/datasets/{name}/worst",
        _json,
        params={"fraction": fraction},
        idempotent=True,
    )


def spot_check(name: str, fraction: float = 0.05, seed: int = 0) -> Op[dict[str, Any]]:
    return Op(
        "POST",
        f"/datasets/{name}/spot-checks",
        _json,
        json={"fraction": fraction, "seed": seed},
        idempotent=False,
    )


def spot_check_status(check_id: int) -> Op[dict[str, Any]]:
    return Op("GET", f"/spot-checks/{check_id}", _json)


# ---- mixing ----


def _manifest(response: httpx.Response) -> Manifest:
    raise_for(response)
    if response.headers.get("content-type", "").startswith(columnar.MEDIA_TYPE):
        return columnar.parse(response.content)
    return columnar.Manifest.from_json(response.json())


def mix(**params: Any) -> Op[Manifest]:
    """A manifest, read as columns (`format=columnar`); presigned URLs come as JSON, since each
    entry carries its own."""
    query = _params(params)
    query.setdefault("format", "json" if query.get("urls") == "presigned" else "columnar")
    return Op("GET", "/mix", _manifest, params=query)


def mix_weights(temperatures: list[float], **params: Any) -> Op[dict[str, Any]]:
    return Op("GET", "/mix/weights", _json, params=_params({"T": temperatures, **params}))


def store_mix(**params: Any) -> Op[dict[str, Any]]:
    # The same parameters and eligible set give the same id: storing twice is harmless.
    return Op("POST", "/mixes", _json, params=_params(params))


def stored_mix(mix_id: str) -> Op[dict[str, Any]]:
    return Op("GET", f"/mixes/{mix_id}", _json)


def weight_sets() -> Op[list[dict[str, Any]]]:
    return Op("GET", "/weight-sets", _json)


def weight_set(name: str, version: int | None = None) -> Op[dict[str, Any]]:
    return Op("GET", f"/weight-sets/{name}", _json, params=_params({"version": version}))


def weight_set_versions(name: str) -> Op[list[dict[str, Any]]]:
    return Op("GET", f"/weight-sets/{name}/versions", _json)


def put_weight_set(
    name: str,
    weights: dict[str, float],
    group_by: str = "dataset",
    source: str = "",
    notes: str = "",
) -> Op[dict[str, Any]]:
    """Store a new version; `mix(strategy="weights", weight_set=name)` uses the latest."""
    body = {"group_by": group_by, "weights": weights, "source": source, "notes": notes}
    return Op("PUT", f"/weight-sets/{name}", _json, json=body, idempotent=False)


def learn_weights(
    name: str, group_by: str = "dataset", steps: int = 50, seed: int = 0, **options: Any
) -> Op[dict[str, Any]]:
    """Queue the CPU learner; poll `learn_job(name, id)` until its state is done."""
    body = {"group_by": group_by, "steps": steps, "seed": seed, **options}
    return Op("POST", f"/weight-sets/{name}/learn", _json, json=body, idempotent=False)


def learn_job(name: str, job_id: int) -> Op[dict[str, Any]]:
    return Op("GET", f"/weight-sets/{name}/learn/{job_id}", _json)


def start_export(mix_id: str, format: str, **options: Any) -> Op[dict[str, Any]]:
    """Write a stored manifest as a dataset (lerobot-v3, lerobot-v2.1, hdf5): a job. The
    same manifest and options name the same export, so sending it twice is safe."""
    body = {"format": format, **options}
    return Op("POST", f"/mixes/{mix_id}/exports", _json, json=body, idempotent=True)


def export(export_id: str) -> Op[dict[str, Any]]:
    return Op("GET", f"/exports/{export_id}", _json)


def frame(episode_id: str, topic: str, t: float = 0.0, width: int = 320) -> Op[bytes]:
    """A camera frame as JPEG: the one nearest `t` seconds after the first action."""

    def parse(r: httpx.Response) -> bytes:
        raise_for(r)
        return r.content

    params = {"topic": topic, "t": t, "width": width}
    return Op("GET", f"/episodes/{episode_id}/frames", parse, params=params)


def mix_exports(mix_id: str) -> Op[list[dict[str, Any]]]:
    return Op("GET", f"/mixes/{mix_id}/exports", _json)


def export_archive(export_id: str) -> Op[bytes]:
    """The whole tar in memory (`WinnowClient.download_export` streams it to a file)."""

    def parse(r: httpx.Response) -> bytes:
        raise_for(r)
        return r.content

    return Op("GET", f"/exports/{export_id}/archive", parse)


def mix_overlap(mix_id: str, other: str, limit: int = 1000) -> Op[dict[str, Any]]:
    """Episodes of one stored manifest also in another (the same, or near-duplicates)."""
    return Op("GET", f"/mixes/{mix_id}/overlap", _json, params={"with": other, "limit": limit})


def mix_changes(mix_id: str, limit: int = 1000) -> Op[dict[str, Any]]:
    """A stored manifest's episodes deleted or edited since, with the labels it saw."""
    return Op("GET", f"/mixes/{mix_id}/changes", _json, params={"limit": limit})


# ---- system ----


def whoami() -> Op[WhoAmI]:
    return Op("GET", "/whoami", _json)


def health() -> Op[dict[str, Any]]:
    def parse(r: httpx.Response) -> dict[str, Any]:
        if r.status_code not in (200, 503):
            raise_for(r)
        body: dict[str, Any] = r.json()
        return body

    return Op("GET", "/health", parse)


def create_key(role: str, name: str = "") -> Op[dict[str, Any]]:
    return Op("POST", "/keys", _json, json={"role": role, "name": name}, idempotent=False)


def revoke_key(key_id: str) -> Op[dict[str, Any]]:
    return Op("DELETE", f"/keys/{key_id}", _json)


def download(episode_id: str) -> Op[bytes]:
    def parse(r: httpx.Response) -> bytes:
        raise_for(r)
        return r.content

    return Op("GET", f"/episodes/{episode_id}/mcap", parse)


# ---- dataset configuration and administration ----


def dataset_config(name: str) -> Op[dict[str, Any]]:
    return Op("GET", f"/datasets/{name}/config", _json)


def set_dataset_config(name: str, config: dict[str, Any]) -> Op[dict[str, Any]]:
    return Op("PUT", f"/datasets/{name}/config", _json, json=config)


def policy(name: str) -> Op[dict[str, Any]]:
    return Op("GET", f"/datasets/{name}/policy", _json)


def set_policy(name: str, policy: dict[str, Any]) -> Op[dict[str, Any]]:
    return Op("PUT", f"/datasets/{name}/policy", _json, json=policy)


def rescore(name: str) -> Op[dict[str, Any]]:
    return Op("POST", f"/datasets/{name}/rescore", _json)


def compare(a: str, b: str, seed: int = 0) -> Op[dict[str, Any]]:
    return Op("GET", "/datasets/compare", _json, params={"a": a, "b": b, "seed": seed})


def spot_checks(name: str) -> Op[list[dict[str, Any]]]:
    return Op("GET", f"/datasets/{name}/spot-checks", _json)


def keys() -> Op[list[dict[str, Any]]]:
    return Op("GET", "/keys", _json)


def metrics() -> Op[str]:
    return Op("GET", "/metrics", _text)


def events(since: int | None = None) -> Op[None]:
    """The server-sent event stream; the clients read it with `events()` (a stream)."""
    return Op("GET", "/events", _none, params=_params({"since": since}))


def parse_events(lines: Iterator[str]) -> Iterator[dict[str, Any]]:
    """Server-sent events → {"id", "kind", **data}; comments and heartbeats skipped."""
    import json as _json_module

    event: dict[str, Any] = {}
    for line in lines:
        if not line:
            if "data" in event:
                data = _json_module.loads(event.pop("data"))
                yield {"id": int(event.get("id", 0)), "kind": event.get("event", "message"), **data}
            event = {}
        elif line.startswith(":"):
            continue
        else:
            field, _, value = line.partition(":")
            event[field] = value[1:] if value.startswith(" ") else value


def cancel_upload(upload_id: str) -> Op[None]:
    """Drop an unfinished resumable upload (tus termination); `uploader` does the rest."""
    return Op("DELETE", f"/uploads/{upload_id}", _none, headers={"Tus-Resumable": "1.0.0"})

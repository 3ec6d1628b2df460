"""The sync and async clients: the same endpoints (from `ops`), the same retries and errors.

with WinnowClient("http://127.0.0.1:8000", key) as c:
    ep = c.upload(Path("episode.mcap"), dataset="pick")
async with AsyncWinnowClient(url, key) as c:
    ep = await c.episode(ep["id"])
"""

from __future__ import annotations

import asyncio
import hashlib
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any, Concatenate, ParamSpec, TypeVar

import httpx

from winnow_client import ops
from winnow_client.models import Episode
from winnow_client.ops import raise_for

P = ParamSpec("P")
T = TypeVar("T")
__all__ = ["AsyncWinnowClient", "WinnowClient", "sha256_file"]
sha256_file = ops.sha256_file
USER_AGENT = "winnow-client/0.2"


def _sync(build: Callable[P, ops.Op[T]]) -> Callable[Concatenate[WinnowClient, P], T]:
    def method(self: WinnowClient, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return self.call(build(*args, **kwargs))

    method.__name__, method.__doc__ = build.__name__, build.__doc__
    return method


def _async(
    build: Callable[P, ops.Op[T]],
) -> Callable[Concatenate[AsyncWinnowClient, P], Awaitable[T]]:
    async def method(self: AsyncWinnowClient, /, *args: P.args, **kwargs: P.kwargs) -> T:
        return await self.call(build(*args, **kwargs))

    method.__name__, method.__doc__ = build.__name__, build.__doc__
    return method


def _headers(api_key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {api_key}", "User-Agent": USER_AGENT}


class WinnowClient:
    def __init__(
        self,
        base_url: str,
        api_key: str,
        *,
        timeout: float = 60.0,
        retry: ops.Retry | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.retry = retry or ops.Retry()
        self._http = httpx.Client(
            base_url=base_url, headers=_headers(api_key), timeout=timeout, transport=transport
        )

    def __enter__(self) -> WinnowClient:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    @property
    def http(self) -> httpx.Client:
        """The underlying httpx client (for the resumable-upload protocol)."""
        return self._http

    def call(self, op: ops.Op[T]) -> T:
        attempt = 0
        while True:
            try:
                r = self._http.request(
                    op.method,
                    op.path,
                    params=op.params,
                    json=op.json,
                    headers=op.headers,
                    content=op.body() if op.body is not None else None,
                )
            except httpx.TransportError as exc:
                if not self.retry.should_retry(op, attempt, error=exc):
                    raise
                time.sleep(self.retry.delay(attempt, None))
            else:
                if not self.retry.should_retry(op, attempt, response=r):
                    return op.parse(r)
                time.sleep(self.retry.delay(attempt, r))
            attempt += 1

    upload = _sync(ops.upload)
    upload_batch = _sync(ops.upload_batch)
    episode = _sync(ops.episode)
    known = _sync(ops.known)
    episodes_page = _sync(ops.episodes_page)
    series = _sync(ops.series)
    inspect = _sync(ops.inspect)
    review = _sync(ops.review)
    reviews = _sync(ops.reviews)
    edit = _sync(ops.edit)
    delete = _sync(ops.delete)
    edits = _sync(ops.edits)
    bulk_edit = _sync(ops.bulk_edit)
    bulk_review = _sync(ops.bulk_review)
    datasets = _sync(ops.datasets)
    report = _sync(ops.report)
    report_text = _sync(ops.report_text)
    normalization = _sync(ops.normalization)
    flags_summary = _sync(ops.flags_summary)
    flag_reasons = _sync(ops.flag_reasons)
    worst = _sync(ops.worst)
    spot_check = _sync(ops.spot_check)
    spot_check_status = _sync(ops.spot_check_status)
    mix = _sync(ops.mix)
    mix_weights = _sync(ops.mix_weights)
    store_mix = _sync(ops.store_mix)
    stored_mix = _sync(ops.stored_mix)
    mix_changes = _sync(ops.mix_changes)
    mix_overlap = _sync(ops.mix_overlap)
    start_export = _sync(ops.start_export)
    export = _sync(ops.export)
    mix_exports = _sync(ops.mix_exports)
    frame = _sync(ops.frame)
    export_archive = _sync(ops.export_archive)
    weight_sets = _sync(ops.weight_sets)
    weight_set = _sync(ops.weight_set)
    weight_set_versions = _sync(ops.weight_set_versions)
    put_weight_set = _sync(ops.put_weight_set)
    learn_weights = _sync(ops.learn_weights)
    learn_job = _sync(ops.learn_job)
    whoami = _sync(ops.whoami)
    health = _sync(ops.health)
    create_key = _sync(ops.create_key)
    revoke_key = _sync(ops.revoke_key)
    download_bytes = _sync(ops.download)
    dataset_config = _sync(ops.dataset_config)
    set_dataset_config = _sync(ops.set_dataset_config)
    policy = _sync(ops.policy)
    set_policy = _sync(ops.set_policy)
    rescore = _sync(ops.rescore)
    compare = _sync(ops.compare)
    spot_checks = _sync(ops.spot_checks)
    keys = _sync(ops.keys)
    metrics = _sync(ops.metrics)
    cancel_upload = _sync(ops.cancel_upload)

    def download_export(
        self,
        export: dict[str, Any],
        path: Path,
        on_bytes: Callable[[int, int], None] | None = None,
    ) -> Path:
        """Download a finished export's tar to `path`, resuming a `path.part` left by an
        interrupted download (HTTP Range), and check its sha256 before renaming it."""
        part = path.with_name(path.name + ".part")
        have = part.stat().st_size if part.exists() else 0
        total = int(export["size_bytes"])
        if have > total:
            part.unlink()
            have = 0
        if have < total:
            headers = {"Range": f"bytes={have}-"} if have else {}
            with self._http.stream("GET", export["links"]["archive"], headers=headers) as r:
                if r.status_code >= 400:
                    r.read()
                    raise_for(r)
                if r.status_code == 200:
                    have = 0  # the server sent the whole file
                with open(part, "ab" if have else "wb") as f:
                    for piece in r.iter_bytes(1 << 20):
                        f.write(piece)
                        have += len(piece)
                        if on_bytes:
                            on_bytes(have, total)
        digest = hashlib.sha256()
        with open(part, "rb") as f:
            while piece := f.read(1 << 20):
                digest.update(piece)
        if digest.hexdigest() != export["sha256"]:
            part.unlink()
            raise ValueError(f"the download hashes to {digest.hexdigest()}, not {export['sha256']}")
        part.replace(path)
        return path

    def episodes(self, **filters: Any) -> Iterator[Episode]:
        """Every episode matching `filters`, across pages."""
        op: ops.Op[Any] | None = ops.episodes_page(**filters)
        while op is not None:
            page = self.call(op)
            yield from page["items"]
            op = ops.next_page(op, page)

    def events(self, since: int | None = None) -> Iterator[dict[str, Any]]:
        """Episode changes as they happen (uploaded, scored, flagged, failed, reviewed)."""
        op = ops.events(since)
        with self._http.stream("GET", op.path, params=op.params, timeout=None) as r:
            if not r.is_success:
                r.read()
                ops.raise_for(r)
            yield from ops.parse_events(r.iter_lines())

    def wait_until_scored(self, episode_id: str, timeout_s: float = 60.0) -> Episode:
        """Poll until the episode is scored or failed, or the deadline passes."""
        deadline = time.monotonic() + timeout_s
        while True:
            ep = self.episode(episode_id)
            if ep["status"] in ("scored", "failed") or time.monotonic() > deadline:
                return ep
            time.sleep(0.25)


class AsyncWinnowClient:
    def __init__(
        self,
        base_url: str,
        api_key: str,
        *,
        timeout: float = 60.0,
        retry: ops.Retry | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.retry = retry or ops.Retry()
        self._http = httpx.AsyncClient(
            base_url=base_url, headers=_headers(api_key), timeout=timeout, transport=transport
        )

    async def __aenter__(self) -> AsyncWinnowClient:
        return self

    async def __aexit__(self, *_: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def call(self, op: ops.Op[T]) -> T:
        attempt = 0
        while True:
            content: Any = None
            if op.body is not None:
                body = op.body()
                content = body if isinstance(body, bytes) else _aiter(body)
            try:
                r = await self._http.request(
                    op.method,
                    op.path,
                    params=op.params,
                    json=op.json,
                    headers=op.headers,
                    content=content,
                )
            except httpx.TransportError as exc:
                if not self.retry.should_retry(op, attempt, error=exc):
                    raise
                await asyncio.sleep(self.retry.delay(attempt, None))
            else:
                if not self.retry.should_retry(op, attempt, response=r):
                    return op.parse(r)
                await asyncio.sleep(self.retry.delay(attempt, r))
            attempt += 1

    upload = _async(ops.upload)
    upload_batch = _async(ops.upload_batch)
    episode = _async(ops.episode)
    known = _async(ops.known)
    episodes_page = _async(ops.episodes_page)
    series = _async(ops.series)
    inspect = _async(ops.inspect)
    review = _async(ops.review)
    reviews = _async(ops.reviews)
    edit = _async(ops.edit)
    delete = _async(ops.delete)
    edits = _async(ops.edits)
    bulk_edit = _async(ops.bulk_edit)
    bulk_review = _async(ops.bulk_review)
    datasets = _async(ops.datasets)
    report = _async(ops.report)
    report_text = _async(ops.report_text)
    normalization = _async(ops.normalization)
    flags_summary = _async(ops.flags_summary)
    flag_reasons = _async(ops.flag_reasons)
    worst = _async(ops.worst)
    spot_check = _async(ops.spot_check)
    spot_check_status = _async(ops.spot_check_status)
    mix = _async(ops.mix)
    mix_weights = _async(ops.mix_weights)
    store_mix = _async(ops.store_mix)
    stored_mix = _async(ops.stored_mix)
    mix_changes = _async(ops.mix_changes)
    mix_overlap = _async(ops.mix_overlap)
    start_export = _async(ops.start_export)
    export = _async(ops.export)
    mix_exports = _async(ops.mix_exports)
    frame = _async(ops.frame)
    export_archive = _async(ops.export_archive)
    weight_sets = _async(ops.weight_sets)
    weight_set = _async(ops.weight_set)
    weight_set_versions = _async(ops.weight_set_versions)
    put_weight_set = _async(ops.put_weight_set)
    learn_weights = _async(ops.learn_weights)
    learn_job = _async(ops.learn_job)
    whoami = _async(ops.whoami)
    health = _async(ops.health)
    create_key = _async(ops.create_key)
    revoke_key = _async(ops.revoke_key)
    download_bytes = _async(ops.download)
    dataset_config = _async(ops.dataset_config)
    set_dataset_config = _async(ops.set_dataset_config)
    policy = _async(ops.policy)
    set_policy = _async(ops.set_policy)
    rescore = _async(ops.rescore)
    compare = _async(ops.compare)
    spot_checks = _async(ops.spot_checks)
    keys = _async(ops.keys)
    metrics = _async(ops.metrics)
    cancel_upload = _async(ops.cancel_upload)

    async def events(self, since: int | None = None) -> AsyncIterator[dict[str, Any]]:
        op = ops.events(since)
        async with self._http.stream("GET", op.path, params=op.params, timeout=None) as r:
            if not r.is_success:
                await r.aread()
                ops.raise_for(r)
            buffered: list[str] = []
            async for line in r.aiter_lines():
                buffered.append(line)
                if line == "":
                    for event in ops.parse_events(iter(buffered)):
                        yield event
                    buffered = []

    async def episodes(self, **filters: Any) -> AsyncIterator[Episode]:
        op: ops.Op[Any] | None = ops.episodes_page(**filters)
        while op is not None:
            page = await self.call(op)
            for item in page["items"]:
                yield item
            op = ops.next_page(op, page)


async def _aiter(pieces: Iterator[bytes]) -> AsyncIterator[bytes]:
    for piece in pieces:
        yield piece

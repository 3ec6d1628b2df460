"""Shared test helpers: episode files written with the real mcap writers, and uploads through
the real API. Test modules import helpers from here, never from each other."""

from __future__ import annotations

import io
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import numpy as np

from service.mcapio.write import ExtraTopic, write_episode
from tests.conftest import Live

OCTET = {"Content-Type": "application/octet-stream"}

UNPARSEABLE_CAMERA = ExtraTopic(
    topic="/camera/rgb",
    schema_name="sensor_msgs/msg/Image",
    schema_encoding="ros2msg",
    schema_data=b"this is {{ not a ros2 message definition",
    message_encoding="cdr",
    payload=b"\xff" * 512,
    every=3,
)


def actions(n: int = 40, dims: int = 7, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, dims))


def episode_bytes(
    n: int = 40,
    *,
    metadata: dict[str, str] | None = None,
    seed: int = 0,
    **kw: Any,
) -> bytes:
    buf = io.BytesIO()
    a = actions(n, seed=seed)
    write_episode(
        buf,
        actions=a,
        observations=a[:, :3] * 2,
        metadata={"dataset": "pick", "task": "pick"} if metadata is None else metadata,
        **kw,
    )
    return buf.getvalue()


def upload(
    api: httpx.Client,
    actions: np.ndarray,
    *,
    obs: np.ndarray | None = None,
    times: np.ndarray | None = None,
    extra: list[ExtraTopic] | None = None,
    **meta: str,
) -> str:
    buf = io.BytesIO()
    metadata = {"dataset": "d", "task": "pick up the cup", "success": "true", **meta}
    write_episode(
        buf,
        actions=actions,
        observations=obs,
        times_ns=times,
        metadata=metadata,
        extra_topics=extra or [],
    )
    r = api.post("/episodes", content=buf.getvalue(), headers=OCTET)
    assert r.status_code == 202, r.text
    episode_id: str = r.json()["id"]
    return episode_id


def smooth(n: int, dims: int = 3, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)[:, None]
    return np.sin(2 * np.pi * t * rng.uniform(0.5, 1.5, dims)) + rng.normal(0, 1e-3, (n, dims))


def reasons(api: httpx.Client, episode_id: str) -> dict[str, dict[str, Any]]:
    return {f["reason"]: f for f in api.get(f"/episodes/{episode_id}").json()["flags"]}


def populate_mix(live: Live, api: httpx.Client) -> dict[str, list[str]]:
    ids: dict[str, list[str]] = {"big": [], "mid": [], "tiny": []}
    for name, count in (("big", 12), ("mid", 6), ("tiny", 2)):
        for i in range(count):
            task = "pick" if i % 2 else "place"
            ids[name].append(
                upload(
                    api,
                    smooth(30, seed=zlib.crc32(f"{name}{i}".encode()) % 1000),
                    dataset=name,
                    task=task,
                )
            )
    bad = smooth(30)
    bad[2, 0] = np.nan
    ids["bad"] = [upload(api, bad, dataset="mid")]
    live.drain()
    return ids


def stored_blobs(live: Live) -> list[str]:
    """Everything the blob store holds, staged or committed, on either backend: local files
    under the blob root, or S3 objects and unfinished multipart uploads under the prefix."""
    from service.storage.local import LocalBlobStore
    from service.storage.s3 import S3BlobStore

    store = live.runtime.blobs
    if isinstance(store, LocalBlobStore):
        return sorted(str(p) for p in store.root.rglob("*") if p.is_file())
    assert isinstance(store, S3BlobStore), type(store)
    objects = store.client.list_objects_v2(Bucket=store.bucket, Prefix=store.prefix)
    uploads = store.client.list_multipart_uploads(Bucket=store.bucket, Prefix=store.prefix)
    return sorted(
        [o["Key"] for o in objects.get("Contents", [])]
        + [f"multipart:{u['Key']}" for u in uploads.get("Uploads", [])]
    )


@contextmanager
def updates_by_transaction(engine: Any) -> Iterator[list[list[str]]]:
    """The tables each transaction on `engine` UPDATEs, in order, while the block runs (one
    list per transaction, kept apart per connection, so concurrent ones do not mix)."""
    from sqlalchemy import event

    seen: list[list[str]] = []
    open_: dict[int, list[str]] = {}

    def begin(conn: Any) -> None:
        open_[id(conn)] = []
        seen.append(open_[id(conn)])

    def record(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        words = statement.split()
        if words and words[0].upper() == "UPDATE" and id(conn) in open_:
            open_[id(conn)].append(words[1].strip('"'))

    event.listen(engine, "begin", begin)
    event.listen(engine, "before_cursor_execute", record)
    try:
        yield seen
    finally:
        event.remove(engine, "before_cursor_execute", record)
        event.remove(engine, "begin", begin)


def assert_counter_first(seen: list[list[str]]) -> None:
    """Every transaction that updates episode rows and bumps the eligibility counter takes the
    counter row first (the one lock order, service/db/generation.py)."""
    both = [t for t in seen if "episodes" in t and "counters" in t]
    assert both, seen
    for tables in both:
        assert tables.index("counters") < tables.index("episodes"), tables

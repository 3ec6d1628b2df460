"""Batch uploads: many episodes in one request, as a tar archive of MCAP files (importers).

Every member gets the checks one upload gets (its sha256, the MCAP framing, every chunk's CRC
and records) and is judged alone: a bad file is refused with its reason and the others are
stored. Members are stored in groups as the archive streams in: the group's blobs are
published, then its rows commit in one transaction (one commit, one job insert, one events
insert and one counter step for the group, where single uploads pay each once per episode).
So memory and staged bytes stay bounded whatever the archive's size, and an answered member
is durable like an answered upload.

The archive's own framing is judged as a whole: a damaged header, a body that ends inside a
member or bytes after the end of the archive stop the request with 400 `invalid_archive`,
naming what the groups before it stored (they stand: sending the archive again answers them
as duplicates, by content).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import anyio.to_thread
from sqlalchemy import insert
from sqlalchemy.exc import IntegrityError

from service.datasets.repository import get_config
from service.db import generation, locks
from service.db.engine import reading, transaction
from service.db.models import Episode
from service.episodes import repository
from service.errors import (
    InvalidArchive,
    InvalidMcap,
    PayloadTooLarge,
    Unprocessable,
    WinnowError,
)
from service.events.repository import emit_many
from service.ingest.metadata import EpisodeMeta, merge
from service.ingest.scanner import ScanResult
from service.ingest.tarstream import Member, TarError, TarReader
from service.ingest.upload import (
    Sink,
    UploadRequest,
    UploadResult,
    check_declared_length,
    columns_of,
    duplicate_of,
    new_episode,
    store_one,
)
from service.jobs import queue
from service.runtime import Runtime
from service.storage.blobs import Barrier, storage_errors

MAX_MEMBERS = 1000
# A group commits once it holds this many bytes or members: big enough that a commit's cost
# is shared, small enough that staged copies (in memory, for small files on S3) stay bounded.
GROUP_BYTES = 64 << 20
GROUP_MEMBERS = 200
_PIECE = 4 << 20  # body bytes handed to the worker thread at a time
_NAME_MAX = 1000


@dataclass
class Entry:
    """One member of the archive: what it became, or why it was refused."""

    name: str
    size: int = 0
    sink: Sink | None = None
    scan: ScanResult | None = None
    sha: str = ""
    meta: EpisodeMeta | None = None
    result: UploadResult | None = None
    error: WinnowError | None = None

    def drop(self, error: WinnowError) -> None:
        self.error = error
        if self.sink is not None:
            self.sink.staged.abort()
            self.sink = None


@dataclass
class BatchResult:
    entries: list[Entry] = field(default_factory=list)


class _Batch:
    """Receives the archive's members (TarReader's handler); runs in a worker thread."""

    def __init__(self, rt: Runtime, req: UploadRequest) -> None:
        self.rt, self.req = rt, req
        self.entries: list[Entry] = []
        self.group: list[Entry] = []
        self.group_bytes = 0
        # Opened at the group's first member, before its first staged write (see Barrier).
        self.barrier: Barrier | None = None

    def begin(self, member: Member) -> None:
        if len(self.entries) >= MAX_MEMBERS:
            raise PayloadTooLarge(
                f"more than {MAX_MEMBERS} files in one archive; send them in several requests",
                detail={"items": items_of(self.entries)},
            )
        entry = Entry(name=member.name[:_NAME_MAX], size=member.size)
        self.entries.append(entry)
        # No limit of its own on one file: the archive's (the upload limit) holds it.
        if member.not_a_file is not None:
            entry.error = InvalidMcap(f"{member.not_a_file}, not an MCAP file")
        else:
            with storage_errors("starting the upload"):
                if self.barrier is None:
                    self.barrier = self.rt.blobs.barrier()
                entry.sink = Sink(self.rt)

    def data(self, piece: memoryview) -> None:
        entry = self.entries[-1]
        if entry.sink is None:
            return  # refused already: its bytes are stepped over
        try:
            entry.sink.absorb(piece)
        except InvalidMcap as exc:
            entry.drop(exc)
        else:
            entry.sink.size += len(piece)

    def end(self) -> None:
        entry = self.entries[-1]
        sink = entry.sink
        if sink is None:
            return
        try:
            entry.scan = sink.finish(accept_truncated=self.req.accept_truncated)
        except InvalidMcap as exc:
            entry.drop(exc)
            return
        entry.sha = sink.hasher.hexdigest()
        try:
            entry.meta = merge(entry.scan.episode, self.req.overrides, records=entry.scan.metadata)
        except Unprocessable as exc:  # this file's labels (no dataset, say): it alone
            entry.drop(exc)
            return
        self.group.append(entry)
        self.group_bytes += sink.size
        if self.group_bytes >= GROUP_BYTES or len(self.group) >= GROUP_MEMBERS:
            self.flush()

    def flush(self) -> None:
        group, self.group, self.group_bytes = self.group, [], 0
        barrier, self.barrier = self.barrier, None
        try:
            if group:
                assert barrier is not None
                store_group(self.rt, group, self.req, barrier)
        finally:
            if barrier is not None:
                barrier.release()
            for entry in group:
                if entry.sink is not None:
                    entry.sink.staged.abort()  # the staged copy; a published blob stays
                    entry.sink = None

    def abort(self) -> None:
        if self.barrier is not None:
            self.barrier.release()
            self.barrier = None
        for entry in self.entries:
            if entry.sink is not None:
                entry.sink.staged.abort()
                entry.sink = None


def store_group(rt: Runtime, group: list[Entry], req: UploadRequest, barrier: Barrier) -> None:
    """Store the group's members (checked, staged, hashed): one read for earlier copies and
    labels, the new blobs published through the barrier and made durable together, then one
    transaction for every new member's rows."""
    with reading(rt.factory) as s:
        earlier = repository.by_shas(s, sorted({e.sha for e in group}))
        labels = {ds: get_config(s, ds).labels for ds in {e.meta.dataset for e in group if e.meta}}
    first: dict[str, Entry] = {}
    fresh: list[Entry] = []
    for entry in group:
        assert entry.scan is not None and entry.meta is not None and entry.sink is not None
        if labels.get(entry.meta.dataset):  # the dataset says where its recorder writes labels
            try:
                entry.meta = merge(
                    entry.scan.episode,
                    req.overrides,
                    records=entry.scan.metadata,
                    labels=labels[entry.meta.dataset],
                )
            except Unprocessable as exc:
                entry.drop(exc)
                continue
        if entry.sha in earlier:
            entry.result = duplicate_of(earlier[entry.sha], entry.meta, req)
        elif entry.sha not in first:
            first[entry.sha] = entry
            fresh.append(entry)
    with storage_errors("publishing the upload"):
        for entry in fresh:
            assert entry.sink is not None
            barrier.publish(entry.sink.staged, entry.sha)  # kept staged until the rows commit
        barrier.close()  # durable before any row names them
    try:
        episodes = _commit(rt, fresh, req)
    except IntegrityError:
        # An upload of some of these bytes committed since the read above (possible where
        # writers do not serialise, as on PostgreSQL): each member on its own path.
        for entry in fresh:
            assert entry.sink is not None and entry.scan is not None and entry.meta is not None
            entry.result = store_one(rt, entry.sink, entry.scan, entry.meta, entry.sha, req)
    else:
        for entry, episode in zip(fresh, episodes, strict=True):
            entry.result = UploadResult(episode, created=True)
    for entry in group:
        if entry.result is None and entry.error is None:  # the same bytes twice: the first
            stored = first[entry.sha].result
            assert stored is not None and entry.meta is not None
            entry.result = duplicate_of(stored.episode, entry.meta, req)


def _commit(rt: Runtime, fresh: list[Entry], req: UploadRequest) -> list[Episode]:
    """One transaction for the new members' rows, as `store_one` writes them for one."""
    if not fresh:
        return []
    episodes = []
    with transaction(rt.factory) as s:
        # In hash order: two batches sharing files take the blobs' locks in one order.
        for entry in sorted(fresh, key=lambda e: e.sha):
            assert entry.sink is not None
            locks.blob(s, entry.sha, exclusive=False)
            with storage_errors("publishing the upload"):
                if not rt.blobs.exists(entry.sha):  # a remover took it since: ours goes back
                    entry.sink.staged.publish(entry.sha)
        for entry in fresh:
            assert entry.scan is not None and entry.meta is not None and entry.sink is not None
            size = entry.sink.size
            episodes.append(new_episode(entry.scan, entry.meta, entry.sha, size, req.api_key_id))
        s.connection().execute(insert(Episode), [columns_of(e) for e in episodes])
        ids = [e.id for e in episodes]
        queue.enqueue_many(s, ids, max_attempts=rt.settings.max_attempts)
        emit_many(
            s, [("uploaded", e.id, e.dataset, {"size_bytes": e.size_bytes}) for e in episodes]
        )
        generation.bump(s, ids)  # last: the counter's lock lasts the commit only
    return episodes


async def receive_batch(rt: Runtime, body: AsyncIterator[bytes], req: UploadRequest) -> BatchResult:
    limit = check_declared_length(rt, req)
    batch = _Batch(rt, req)
    reader = TarReader(batch)
    size = 0
    try:
        # The pieces as they came, handed on together: no copy into one buffer and out again.
        pending: list[bytes] = []
        held = 0
        async for piece in body:
            size += len(piece)
            if size > limit:
                raise PayloadTooLarge(
                    f"the body exceeds the limit of {limit} bytes (WINNOW_MAX_UPLOAD_BYTES)",
                    detail={"items": items_of(batch.entries)},
                )
            pending.append(piece)
            held += len(piece)
            if held >= _PIECE:
                await anyio.to_thread.run_sync(_feed, reader, pending, batch)
                pending, held = [], 0
        await anyio.to_thread.run_sync(_feed, reader, pending, batch, True)
    finally:
        await anyio.to_thread.run_sync(batch.abort)
    if not batch.entries:
        raise InvalidArchive("the tar archive holds no files")
    return BatchResult(batch.entries)


def _feed(reader: TarReader, pieces: list[bytes], batch: _Batch, last: bool = False) -> None:
    try:
        for data in pieces:
            reader.feed(data)
        if last:
            reader.finish()
            batch.flush()
    except TarError as exc:
        batch.abort()  # the members of the unfinished group: not stored
        stored = sum(e.result is not None for e in batch.entries)
        message = str(exc)
        if batch.entries:
            message += (
                f". Files stored before it: {stored} (detail.items); the rest of the archive "
                "was not stored"
            )
        raise InvalidArchive(
            message, detail={"offset": reader.offset, "items": items_of(batch.entries)}
        ) from None


def items_of(entries: list[Entry]) -> list[dict[str, Any]]:
    """Each member's outcome, in archive order, as the API answers it."""
    out = []
    for e in entries:
        item: dict[str, Any] = {"name": e.name}
        if e.result is not None:
            episode = e.result.episode
            item |= {
                "status": 202 if e.result.created else 200,
                "id": episode.id,
                "sha256": episode.sha256,
                "dataset": episode.dataset,
                "duplicate": not e.result.created,
                "warnings": e.result.warnings(),
            }
        elif e.error is not None:
            error: dict[str, Any] = {"code": e.error.code, "message": e.error.message}
            item |= {"status": e.error.status_code, "error": error}
        else:
            continue  # still staged when the request stopped: not stored
        out.append(item)
    return out

"""Sweeping orphan blobs: published files that no row names (episode, export, thumbnail).

How they arise: an upload publishes its blob before it commits the rows that name it (so a row
never lacks its blob); a process that dies between the two leaves the blob unreferenced, and so
does a deletion whose blob removal failed. The sweep removes such blobs once they are older
than a grace period, which keeps it safe against an upload of the same bytes in progress:

- a blob younger than the grace period is left alone (an upload commits its rows within
  seconds of publishing);
- just before a blob is removed, the tables are asked again for its hash, in a transaction
  that takes turns with uploads of the same bytes (service/db/locks.py);
- and an upload that finds, in its transaction, that its blob went meanwhile publishes its
  own staged copy again (service/ingest/upload.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db import locks
from service.db.engine import reading, transaction
from service.db.models import FrameThumbnail
from service.episodes.repository import ids_by_sha
from service.exports.repository import shas_in_use
from service.runtime import Runtime
from service.storage.blobs import storage_errors

BATCH = 500  # hashes looked up per query


@dataclass(frozen=True)
class Swept:
    checked: int  # published blobs looked at
    young: int  # unreferenced but within the grace period: kept
    removed: list[str]


def _in_use(session: Session, hashes: list[str]) -> set[str]:
    """Which of `hashes` a row names: an episode's file, an export's archive, a thumbnail."""
    thumbs = session.scalars(select(FrameThumbnail.sha256).where(FrameThumbnail.sha256.in_(hashes)))
    return set(ids_by_sha(session, hashes)) | shas_in_use(session, hashes) | set(thumbs)


def sweep(rt: Runtime, grace_s: float, *, dry_run: bool = False) -> Swept:
    cutoff = time.time() - grace_s
    checked = young = 0
    removed: list[str] = []
    batch: list[tuple[str, float]] = []

    def flush() -> None:
        nonlocal young
        with reading(rt.factory) as s:
            known = _in_use(s, [sha for sha, _ in batch])
        for sha, written in batch:
            if sha in known:
                continue
            if written > cutoff:
                young += 1
                continue
            # Once more right before removing it, in turn with uploads (service/db/locks.py).
            with transaction(rt.factory) as s:
                locks.blob(s, sha, exclusive=True)
                if _in_use(s, [sha]):
                    continue
                if not dry_run:
                    with storage_errors("removing an orphan blob"):
                        rt.blobs.delete(sha)
            removed.append(sha)
        batch.clear()

    with storage_errors("listing the blob store"):
        for item in rt.blobs.published():
            checked += 1
            batch.append(item)
            if len(batch) >= BATCH:
                flush()
    if batch:
        flush()
    return Swept(checked, young, removed)

"""The bytes of unfinished uploads: one file per upload under `<data_dir>/uploads/`.

Every PATCH holds an exclusive lock on its file (flock), so two requests for one upload cannot
interleave their writes, even from two API processes sharing the data directory. File names are
server-made ids only: no client input reaches a path.
"""

from __future__ import annotations

import fcntl
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

_ID = re.compile(r"^[0-9a-f]{32}$")
READ_PIECE = 4 << 20


class Busy(Exception):
    """Another request is writing this upload."""


def path_for(root: Path, upload_id: str) -> Path:
    if not _ID.match(upload_id):
        raise ValueError(f"not an upload id: {upload_id!r}")
    return root / f"{upload_id}.part"


def create(root: Path, upload_id: str) -> None:
    root.mkdir(parents=True, exist_ok=True)
    path_for(root, upload_id).touch(exist_ok=False)


@contextmanager
def locked(root: Path, upload_id: str) -> Iterator[BinaryIO]:
    """The part file opened for writing, exclusively; raises Busy or FileNotFoundError."""
    f = open(path_for(root, upload_id), "r+b")  # noqa: SIM115 - closed below
    try:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise Busy(upload_id) from None
        yield f
    finally:
        f.close()  # releases the lock


def settle(f: BinaryIO, size: int) -> None:
    """Cut the file to `size` bytes and make them durable."""
    f.flush()
    f.truncate(size)
    os.fsync(f.fileno())


def pieces(root: Path, upload_id: str, length: int) -> Iterator[bytes]:
    with open(path_for(root, upload_id), "rb") as f:
        left = length
        while left > 0:
            piece = f.read(min(READ_PIECE, left))
            if not piece:
                raise OSError(f"upload {upload_id}: file shorter than its recorded length")
            left -= len(piece)
            yield piece


def remove(root: Path, upload_id: str) -> None:
    path_for(root, upload_id).unlink(missing_ok=True)


def sweep(root: Path, keep: set[str], older_than_s: float = 600.0) -> int:
    """Remove part files whose upload row is gone and that are older than `older_than_s`
    (younger ones may belong to an upload being created right now). Returns how many."""
    import time

    removed = 0
    if not root.is_dir():
        return 0
    cutoff = time.time() - older_than_s
    for p in root.glob("*.part"):
        try:
            if p.stem not in keep and p.stat().st_mtime < cutoff:
                p.unlink(missing_ok=True)
                removed += 1
        except FileNotFoundError:
            pass
    return removed

"""The blob-store interface and the factory that picks an implementation from a URL.

Blobs are content-addressed: the name is the sha256 of the bytes, so a blob that exists under a
name is complete by construction. Writers stage bytes somewhere private and `commit` publishes
them atomically under the final name; `abort` leaves nothing behind.
"""

from __future__ import annotations

import errno
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Protocol
from urllib.parse import urlparse

SHA256_HEX_LEN = 64


def is_sha256(value: str) -> bool:
    return len(value) == SHA256_HEX_LEN and all(c in "0123456789abcdef" for c in value)


class StagedBlob(Protocol):
    def write(self, data: bytes | memoryview) -> None: ...

    def publish(self, sha256: str) -> None:
        """Publish the staged bytes under `sha256` and keep them staged, so they can be
        published again (after a deletion raced the writer, service/ingest/upload.py); no
        more writes. Idempotent; `abort` then drops the staged copy, not the blob."""

    def commit(self, sha256: str) -> None:
        """Publish the staged bytes under `sha256`; idempotent if that blob already exists."""

    def abort(self) -> None:
        """Drop the staged bytes; safe to call after commit or twice."""


class Barrier(Protocol):
    """Publishes a group of staged blobs that become durable together, at `close`: where the
    store can make many files durable at once (one `syncfs` on Linux) that replaces a file
    and a directory flush per blob. Opened before the group's first staged write."""

    def publish(self, staged: StagedBlob, sha256: str) -> None: ...

    def close(self) -> None:
        """Return once every blob published through this barrier is durable (raises OSError
        when that cannot be known); then the barrier is spent."""

    def release(self) -> None:
        """Spend the barrier without flushing (the group was given up); safe after close."""


class EachDurable:
    """The barrier for a store whose every publish is durable on its own."""

    def publish(self, staged: StagedBlob, sha256: str) -> None:
        staged.publish(sha256)

    def close(self) -> None:
        pass

    def release(self) -> None:
        pass


class BlobStore(Protocol):
    def stage(self) -> StagedBlob: ...

    def barrier(self) -> Barrier: ...

    def exists(self, sha256: str) -> bool: ...

    def size(self, sha256: str) -> int: ...

    def read_range(self, sha256: str, start: int, end: int) -> Iterator[bytes]:
        """Yield bytes [start, end) in pieces."""

    def local_file(self, sha256: str) -> AbstractContextManager[Path]:
        """A local path to read the blob from (a download for remote stores)."""

    def delete(self, sha256: str) -> None: ...

    def check(self) -> None:
        """Raise if the store cannot be written and read (used by /health)."""

    def sweep_stale(self, older_than_s: float) -> int:
        """Drop staged uploads a crash left behind; returns how many."""

    def published(self) -> Iterator[tuple[str, float]]:
        """Every published blob as (sha256, seconds since the epoch it was written)."""

    def presign(self, sha256: str, expires_s: int) -> str | None:
        """A URL that downloads the blob without the API, or None where the store has none."""


@contextmanager
def storage_errors(what: str) -> Iterator[None]:
    """Turn the store's I/O failures into API errors: 507 for no space, 503 for the rest."""
    from service.errors import InsufficientStorage, StorageUnavailable

    try:
        yield
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise InsufficientStorage(
                f"{what}: no space left on the blob store; nothing was stored"
            ) from None
        raise StorageUnavailable(f"{what}: blob store I/O error ({exc.strerror or exc})") from None
    except Exception as exc:
        # Remote stores (S3) raise their own errors; anything but ours is the store failing.
        if type(exc).__module__.startswith(("botocore", "boto3", "s3transfer", "urllib3")):
            raise StorageUnavailable(f"{what}: the object store failed ({exc})") from None
        raise


def open_blob_store(url: str, *, tmp_dir: Path) -> BlobStore:
    """`tmp_dir` is local scratch space for stores that cannot stage in place (S3)."""
    parsed = urlparse(url)
    if parsed.scheme == "file":
        from service.storage.local import LocalBlobStore

        return LocalBlobStore(Path(parsed.path))
    if parsed.scheme == "s3":
        from service.storage.s3 import S3BlobStore

        if not parsed.netloc:
            raise ValueError(f"blob URL {url!r} names no bucket: use s3://bucket/prefix")
        return S3BlobStore(parsed.netloc, parsed.path, tmp_dir)
    raise ValueError(f"unsupported blob URL scheme {parsed.scheme!r} (use file:// or s3://)")

"""Blobs in a local directory: `<root>/ab/cd/<sha256>`, written via temp file, fsync, rename."""

from __future__ import annotations

import ctypes
import functools
import os
import shutil
import socket
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from service.storage.blobs import Barrier, EachDurable, StagedBlob, is_sha256

READ_PIECE = 1 << 20
_HOST = socket.gethostname().replace("-", "_")


def _owner_gone(name: str) -> bool:
    """True when the staged file's creator ran on this host and is no longer running."""
    parts = name.split("-")
    if len(parts) < 4 or parts[1] != _HOST or not parts[2].isdigit():
        return False
    pid = int(parts[2])
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def _fsync(path: Path) -> None:
    """fsync a file or a directory by its path."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _durable_dirs(path: Path, sync: bool = True) -> None:
    """`path` and any missing parents, each new one's entry fsynced in its parent: a blob's
    name is only as durable as the directories that lead to it (`ab/`, `ab/cd/` are created
    by the first blob that needs them). `sync=False`: a barrier flushes them later."""
    if path.is_dir():
        return
    _durable_dirs(path.parent, sync)
    try:
        path.mkdir()
    except FileExistsError:
        return  # another writer made it, and fsyncs its parent itself
    if sync:
        _fsync(path.parent)


@functools.cache
def _syncfs() -> Callable[[int], int] | None:
    """Linux's syncfs(2), or None elsewhere (then each publish flushes itself)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).syncfs
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_int], ctypes.c_int
    return fn


class SyncfsBarrier:
    """Blobs published without their own flushes, then one syncfs(2) of the store's
    filesystem makes all of them durable (their data, their names and any new directories).

    The descriptor is opened before the group's first staged write: syncfs reports a
    writeback error that happened on the filesystem since its descriptor was opened, so a
    failed write of any of the group's bytes fails the group (503, nothing committed)."""

    def __init__(self, root: Path, syncfs: Callable[[int], int]) -> None:
        self._syncfs = syncfs
        self._fd: int | None = os.open(root, os.O_RDONLY)

    def publish(self, staged: StagedBlob, sha256: str) -> None:
        assert self._fd is not None, "publish after close"
        if isinstance(staged, LocalStagedBlob):
            staged.publish(sha256, sync=False)
        else:
            staged.publish(sha256)

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            if self._syncfs(fd) != 0:
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))
        finally:
            os.close(fd)

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


class LocalStagedBlob:
    def __init__(self, store: LocalBlobStore) -> None:
        self._store = store
        # The owner's host and pid in the name let a restart remove what a crash left at once.
        prefix = f"upload-{_HOST}-{os.getpid()}-"
        fd, name = tempfile.mkstemp(prefix=prefix, suffix=".part", dir=store.tmp_dir)
        self._path = Path(name)
        self._file: BinaryIO | None = os.fdopen(fd, "wb")
        self._gone = False  # the staged file was renamed into place or dropped

    def write(self, data: bytes | memoryview) -> None:
        assert self._file is not None, "write after commit/abort"
        self._file.write(data)

    def _seal(self, sync: bool = True) -> None:
        if self._file is not None:
            self._file.flush()
            if sync:
                os.fsync(self._file.fileno())
            self._file.close()
            self._file = None

    def publish(self, sha256: str, sync: bool = True) -> None:
        """`sync=False`: no flushes of its own; only through a SyncfsBarrier, whose close makes
        the blob durable before anything refers to it."""
        assert not self._gone, "publish after commit/abort"
        self._seal(sync)
        final = self._store.path_for(sha256)
        _durable_dirs(final.parent, sync)
        # A second name for the staged file: atomic like rename, and the staged name stays,
        # so the bytes can be published again.
        try:
            os.link(self._path, final)
        except FileExistsError:
            # The name holds these bytes already (content addressing), but a batch group may
            # have linked them a moment ago and not flushed yet: flush them before our rows.
            if sync:
                _fsync(final)
                _fsync(final.parent)
            return
        except OSError:  # a filesystem without hard links: a copy, renamed into place
            fd, tmp = tempfile.mkstemp(suffix=".part", dir=self._store.tmp_dir)
            with os.fdopen(fd, "wb") as out, open(self._path, "rb") as src:
                shutil.copyfileobj(src, out, READ_PIECE)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, final)
        if sync:
            _fsync(final.parent)

    def commit(self, sha256: str) -> None:
        assert self._file is not None, "commit after commit/abort"
        self._seal()
        final = self._store.path_for(sha256)
        _durable_dirs(final.parent)
        # rename is atomic within one filesystem: readers see no file or the whole file.
        os.replace(self._path, final)
        self._gone = True
        _fsync(final.parent)

    def abort(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if not self._gone:
            self._gone = True
            self._path.unlink(missing_ok=True)


class LocalBlobStore:
    def __init__(self, root: Path) -> None:
        self.root = root
        # Staging inside the root keeps temp files on the same filesystem, so rename is atomic.
        self.tmp_dir = root / ".staging"
        self.tmp_dir.mkdir(parents=True, exist_ok=True)

    def path_for(self, sha256: str) -> Path:
        if not is_sha256(sha256):
            raise ValueError(f"not a sha256 hex digest: {sha256!r}")
        return self.root / sha256[:2] / sha256[2:4] / sha256

    def stage(self) -> LocalStagedBlob:
        return LocalStagedBlob(self)

    def barrier(self) -> Barrier:
        syncfs = _syncfs()
        return SyncfsBarrier(self.root, syncfs) if syncfs is not None else EachDurable()

    def exists(self, sha256: str) -> bool:
        return self.path_for(sha256).is_file()

    def size(self, sha256: str) -> int:
        return self.path_for(sha256).stat().st_size

    def read_range(self, sha256: str, start: int, end: int) -> Iterator[bytes]:
        with open(self.path_for(sha256), "rb") as f:
            f.seek(start)
            left = end - start
            while left > 0:
                piece = f.read(min(READ_PIECE, left))
                if not piece:
                    break
                left -= len(piece)
                yield piece

    @contextmanager
    def local_file(self, sha256: str) -> Iterator[Path]:
        yield self.path_for(sha256)

    def presign(self, sha256: str, expires_s: int) -> str | None:
        return None  # local files are served through the API

    def delete(self, sha256: str) -> None:
        self.path_for(sha256).unlink(missing_ok=True)

    def check(self) -> None:
        probe = self.stage()
        try:
            probe.write(b"ok")
        finally:
            probe.abort()

    def published(self) -> Iterator[tuple[str, float]]:
        for level1 in sorted(self.root.glob("[0-9a-f][0-9a-f]")):
            for path in sorted(level1.glob("[0-9a-f][0-9a-f]/*")):
                if is_sha256(path.name):
                    try:
                        yield path.name, path.stat().st_mtime
                    except FileNotFoundError:  # removed meanwhile
                        continue

    def sweep_stale(self, older_than_s: float) -> int:
        """Remove staged files left by a crash mid-upload: at once when their process is gone
        (same host), else once older than `older_than_s`. Returns how many were removed."""
        import time

        cutoff = time.time() - older_than_s
        removed = 0
        for part in self.tmp_dir.glob("upload-*.part"):
            try:
                if _owner_gone(part.name) or part.stat().st_mtime < cutoff:
                    part.unlink()
                    removed += 1
            except FileNotFoundError:
                pass
        return removed

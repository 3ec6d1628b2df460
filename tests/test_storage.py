"""The local blob store: crash cleanup, and publishing that keeps the staged copy."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import pytest

from service.storage import local


def test_a_restart_removes_what_a_dead_uploader_left_at_once(tmp_path: Path) -> None:
    store = local.LocalBlobStore(tmp_path / "blobs")
    dead = subprocess.Popen(["true"])
    dead.wait()
    left = store.tmp_dir / f"upload-{local._HOST}-{dead.pid}-abc.part"
    left.write_bytes(b"half an upload")
    live = store.stage()  # ours, in flight
    live.write(b"in flight")
    foreign = store.tmp_dir / "upload-otherhost-1-xyz.part"
    foreign.write_bytes(b"another machine's, maybe in flight")
    assert store.sweep_stale(older_than_s=24 * 3600) == 1
    assert not left.exists() and foreign.exists()
    assert len(list(store.tmp_dir.glob("upload-*.part"))) == 2
    live.abort()


def test_publish_keeps_the_staged_copy_until_abort(tmp_path: Path) -> None:
    """The local store's `publish` is a second name for the staged file: it can be published
    again after the blob was removed, and `abort` drops only the staged name."""
    store = local.LocalBlobStore(tmp_path / "blobs")
    data = b"x" * 1000
    sha = hashlib.sha256(data).hexdigest()
    staged = store.stage()
    staged.write(data)
    staged.publish(sha)
    staged.publish(sha)  # idempotent
    assert store.path_for(sha).read_bytes() == data
    with pytest.raises(AssertionError):
        staged.write(b"more")
    store.delete(sha)
    staged.publish(sha)
    assert store.path_for(sha).read_bytes() == data
    staged.abort()
    staged.abort()
    assert store.path_for(sha).read_bytes() == data
    assert list(store.tmp_dir.iterdir()) == []


def test_publish_copies_where_the_filesystem_has_no_hard_links(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = local.LocalBlobStore(tmp_path / "blobs")
    data = b"y" * 5000
    sha = hashlib.sha256(data).hexdigest()

    def no_links(src: object, dst: object) -> None:
        raise PermissionError(1, "Operation not permitted")  # as on some network filesystems

    monkeypatch.setattr("service.storage.local.os.link", no_links)
    staged = store.stage()
    staged.write(data)
    staged.publish(sha)
    assert store.path_for(sha).read_bytes() == data
    store.delete(sha)
    staged.publish(sha)
    staged.abort()
    assert store.path_for(sha).read_bytes() == data
    assert list(store.tmp_dir.iterdir()) == []  # no copy left half-made or staged


def test_a_blob_in_new_directories_makes_each_new_entry_durable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Power loss after a publish must not lose the `ab/` or `ab/cd/` the first blob there
    created: each new directory's entry is fsynced in its parent, then the blob's in its own."""
    store = local.LocalBlobStore(tmp_path / "blobs")
    synced: list[Path] = []
    real = local._fsync

    def record(path: Path) -> None:
        synced.append(Path(path))
        real(path)

    monkeypatch.setattr(local, "_fsync", record)
    data = b"z" * 100
    sha = hashlib.sha256(data).hexdigest()
    staged = store.stage()
    staged.write(data)
    staged.publish(sha)
    final = store.path_for(sha)
    assert synced == [store.root, final.parent.parent, final.parent]
    synced.clear()
    other = next(  # a second blob in the same place (one in 65,536 hashes)
        b
        for b in (f"w{i}".encode() for i in range(10**7))
        if hashlib.sha256(b).hexdigest()[:4] == sha[:4]
    )
    staged = store.stage()
    staged.write(other)
    staged.commit(hashlib.sha256(other).hexdigest())
    assert synced == [final.parent]  # the directories were there: only the blob's entry


def _staged(store: local.LocalBlobStore, data: bytes) -> tuple[local.LocalStagedBlob, str]:
    staged = store.stage()
    staged.write(data)
    return staged, hashlib.sha256(data).hexdigest()


def test_a_barrier_makes_a_group_durable_with_one_syncfs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On Linux a batch's group is published without a flush per file and per directory; one
    syncfs(2) of the store's filesystem, before any row names the blobs, makes all durable."""
    if local._syncfs() is None:
        pytest.skip("no syncfs(2) here")
    store = local.LocalBlobStore(tmp_path / "blobs")
    flushes: list[str] = []
    real_syncfs = local._syncfs()
    assert real_syncfs is not None
    monkeypatch.setattr("service.storage.local.os.fsync", lambda fd: flushes.append("fsync"))

    def syncfs(fd: int) -> int:
        flushes.append("syncfs")
        return real_syncfs(fd)

    barrier = local.SyncfsBarrier(store.root, syncfs)
    blobs = [_staged(store, f"episode {i}".encode() * 100) for i in range(5)]
    for staged, sha in blobs:
        barrier.publish(staged, sha)
    assert flushes == []  # nothing flushed yet, the names are in place
    barrier.close()
    assert flushes == ["syncfs"]
    for staged, sha in blobs:
        assert store.path_for(sha).is_file()
        staged.abort()
    barrier.close()  # spent: a second close flushes nothing
    barrier.release()
    assert flushes == ["syncfs"]


def test_a_failed_syncfs_fails_the_group(tmp_path: Path) -> None:
    import ctypes
    import errno

    store = local.LocalBlobStore(tmp_path / "blobs")

    def failing(fd: int) -> int:
        ctypes.set_errno(errno.EIO)
        return -1

    barrier = local.SyncfsBarrier(store.root, failing)
    staged, sha = _staged(store, b"bytes the disk lost")
    barrier.publish(staged, sha)
    with pytest.raises(OSError) as raised:
        barrier.close()
    assert raised.value.errno == errno.EIO
    staged.abort()


def test_without_syncfs_each_publish_flushes_itself(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(local, "_syncfs", lambda: None)
    store = local.LocalBlobStore(tmp_path / "blobs")
    barrier = store.barrier()
    assert not isinstance(barrier, local.SyncfsBarrier)
    synced: list[Path] = []
    monkeypatch.setattr(local, "_fsync", lambda path: synced.append(Path(path)))
    staged, sha = _staged(store, b"on its own")
    barrier.publish(staged, sha)
    barrier.close()
    assert synced[-1] == store.path_for(sha).parent
    staged.abort()


def test_a_publish_finding_its_name_taken_flushes_what_is_there(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A batch group may have linked the same bytes a moment ago, flushes pending until its
    syncfs: an upload finding the name must not commit its rows on bytes not yet on disk."""
    store = local.LocalBlobStore(tmp_path / "blobs")
    barrier = local.SyncfsBarrier(store.root, lambda fd: 0)  # its flush never comes
    early, sha = _staged(store, b"the same bytes")
    barrier.publish(early, sha)
    synced: list[Path] = []
    monkeypatch.setattr(local, "_fsync", lambda path: synced.append(Path(path)))
    late, _ = _staged(store, b"the same bytes")
    late.publish(sha)
    final = store.path_for(sha)
    assert synced == [final, final.parent]
    for staged in (early, late):
        staged.abort()
    barrier.release()

"""The local blob store's crash cleanup."""

from __future__ import annotations

import subprocess
from pathlib import Path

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

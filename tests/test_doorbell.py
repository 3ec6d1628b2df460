"""The API rings its workers after a commit that queued jobs; idle workers wake at once."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.orm import Session

from service.jobs import doorbell
from tests.conftest import ADMIN_KEY, DEADLINE_S
from tests.factory import episode_bytes
from tests.ports import free_port

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def bell() -> Iterator[tuple[int, int]]:
    read, write = doorbell.new_pipe()
    doorbell.attach(write)
    yield read, write
    doorbell.detach(write)
    os.close(read)


def _pending(fd: int) -> bytes:
    os.set_blocking(fd, False)
    try:
        return os.read(fd, 1 << 20)
    except BlockingIOError:
        return b""


def test_a_commit_that_queued_jobs_rings_and_a_rollback_does_not(
    bell: tuple[int, int], tmp_path: Path
) -> None:
    read, _ = bell
    engine = create_engine(f"sqlite:///{tmp_path / 'b.db'}")
    with Session(engine) as s:
        s.execute(text("CREATE TABLE t (x)"))
        doorbell.queued(s)
        assert _pending(read) == b""  # not before the commit: a worker would find nothing
        s.commit()
    assert _pending(read) == b"\0"
    with Session(engine) as s:
        s.execute(text("INSERT INTO t VALUES (1)"))
        s.commit()  # queued nothing
        doorbell.queued(s)
        s.rollback()
    assert _pending(read) == b""


def test_ringing_never_blocks_on_a_full_pipe_or_fails_on_a_closed_one(
    bell: tuple[int, int],
) -> None:
    read, _ = bell
    for _ in range(70_000):  # past a pipe's 64 KiB: the worker was rung and has not looked
        doorbell.ring()
    assert 0 < len(_pending(read)) <= 70_000
    other_read, other_write = doorbell.new_pipe()
    doorbell.attach(other_write)
    os.close(other_read)  # its worker is gone
    doorbell.ring()
    doorbell.detach(other_write)


def test_a_listener_wakes_its_worker_and_stops_with_the_pipe() -> None:
    read, write = doorbell.new_pipe()
    wake = threading.Event()
    thread = doorbell.listen(read, wake)
    os.write(write, b"\0")
    assert wake.wait(DEADLINE_S)
    os.close(write)  # the API is gone
    thread.join(DEADLINE_S)
    assert not thread.is_alive()
    os.close(read)


def test_an_idle_worker_started_by_serve_scores_an_upload_long_before_its_next_poll(
    tmp_path: Path,
) -> None:
    port = free_port()
    env = {
        **os.environ,
        "WINNOW_DATA_DIR": str(tmp_path / "data"),
        "WINNOW_BOOTSTRAP_ADMIN_KEY": ADMIN_KEY,
        "WINNOW_PORT": str(port),
        "WINNOW_WORKERS": "1",
        "WINNOW_POLL_SECONDS": "3600",  # only the doorbell can wake it within the test
        "WINNOW_LOG_LEVEL": "warning",
    }
    proc = subprocess.Popen([sys.executable, "-m", "service", "serve"], env=env, cwd=ROOT)
    url = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(
            base_url=url, headers={"Authorization": f"Bearer {ADMIN_KEY}"}, timeout=10
        ) as c:
            deadline = time.monotonic() + DEADLINE_S
            while True:
                try:
                    if c.get("/health").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                assert proc.poll() is None and time.monotonic() < deadline, "no server"
                time.sleep(0.05)
            # The worker has looked once at start and found nothing: it is asleep now.
            for seed in range(2):
                r = c.post(
                    "/episodes",
                    content=episode_bytes(40, seed=seed),
                    headers={"Content-Type": "application/octet-stream"},
                )
                assert r.status_code == 202, r.text
                eid = r.json()["id"]
                deadline = time.monotonic() + DEADLINE_S
                while c.get(f"/episodes/{eid}").json()["status"] != "scored":
                    assert time.monotonic() < deadline, "the worker did not wake"
                    time.sleep(0.05)
    finally:
        proc.terminate()
        proc.wait(DEADLINE_S)


def test_one_new_job_wakes_one_worker_taking_turns_and_many_wake_all() -> None:
    pipes = [doorbell.new_pipe() for _ in range(3)]
    for _, write in pipes:
        doorbell.attach(write)
    try:
        for _ in range(3):
            doorbell.ring(1)
        assert [_pending(read) for read, _ in pipes] == [b"\0"] * 3  # one each, in turn
        doorbell.ring(20)
        assert [_pending(read) for read, _ in pipes] == [b"\0"] * 3
    finally:
        for read, write in pipes:
            doorbell.detach(write)
            os.close(read)

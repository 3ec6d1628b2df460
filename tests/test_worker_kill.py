"""SIGKILL a worker process mid-job; another worker completes the job once the lease expires.
And a worker whose database fails keeps running."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text
from sqlalchemy.exc import DBAPIError

from service.db.engine import transaction
from service.db.models import Job
from service.jobs.worker import Outcome, Worker
from service.scoring.registry import load_scorers
from tests.conftest import DEADLINE_S, Live
from tests.factory import actions, episode_bytes, upload

ROOT = Path(__file__).resolve().parents[1]


def _poll(condition: object, what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_killed_worker_loses_nothing(live: Live, api: httpx.Client, tmp_path: Path) -> None:
    live.runtime.settings = live.settings = live.settings.model_copy(update={"lease_seconds": 1.0})
    r = api.post(
        "/episodes", content=episode_bytes(30), headers={"Content-Type": "application/octet-stream"}
    )
    episode_id = r.json()["id"]
    marker = tmp_path / "started"
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "WINNOW_DATA_DIR": str(live.settings.data_dir),
        "WINNOW_DATABASE_URL": live.settings.database_url,
        "WINNOW_BLOB_URL": live.settings.blob_url,
        "WINNOW_LEASE_SECONDS": "1",
        "WINNOW_SCORERS": "tests.slow_scorer:SLOW",
        "WINNOW_TEST_MARKER": str(marker),
    }
    proc = subprocess.Popen([sys.executable, "-m", "service", "worker"], env=env, cwd=ROOT)
    try:
        _poll(marker.exists, "the worker to start the job")
        with transaction(live.runtime.factory) as s:
            job = s.query(Job).one()
            assert job.state == "running" and job.worker and job.worker.endswith(f":{proc.pid}")
        proc.send_signal(signal.SIGKILL)
        proc.wait(DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # The dead worker's lease runs out; the next worker to look takes the job over.
    _poll(lambda: live.drain() > 0, "another worker to reclaim the job")
    ep = api.get(f"/episodes/{episode_id}").json()
    assert ep["status"] == "scored" and ep["metrics"]["length"]["value"] == 30
    with transaction(live.runtime.factory) as s:
        job = s.query(Job).one()
        assert (job.state, job.attempts) == ("done", 2)
        assert not job.worker or not job.worker.endswith(f":{proc.pid}")


@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_a_database_error_does_not_end_the_worker_loop(
    live: Live, api: httpx.Client, caplog: pytest.LogCaptureFixture
) -> None:
    """The first claim fails with a real driver error (a statement the database refuses); the
    long-running loop logs it, waits and goes on to score the job. `until_empty` (the CLI's
    one-shot mode) lets the error through instead."""
    episode_id = upload(api, actions(40))
    settings = live.settings.model_copy(update={"poll_seconds": 0.01})
    worker = Worker(settings, live.runtime.factory, live.runtime.blobs, load_scorers())
    stop = threading.Event()
    real = worker.run_batch
    calls = 0

    def flaky(limit: int | None = None) -> list[Outcome]:
        nonlocal calls
        calls += 1
        if calls == 1:
            with transaction(live.runtime.factory) as s:
                s.execute(text("SELECT * FROM no_such_table"))
        outcomes = real(limit)
        if outcomes:
            stop.set()
        return outcomes

    worker.run_batch = flaky  # type: ignore[method-assign]
    with caplog.at_level(logging.ERROR, logger="winnow.worker"):
        assert worker.run(stop=stop) == 1
    assert "the database failed; trying again" in caplog.text
    assert api.get(f"/episodes/{episode_id}").json()["status"] == "scored"

    calls = 0
    stop.clear()
    upload(api, actions(40, seed=1))
    with pytest.raises(DBAPIError):
        worker.run(until_empty=True, stop=stop)

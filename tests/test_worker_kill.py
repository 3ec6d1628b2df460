"""SIGKILL a worker process mid-job; another worker completes the job once the lease expires."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from service.db.engine import transaction
from service.db.models import Job
from tests.conftest import DEADLINE_S, Live
from tests.factory import episode_bytes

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

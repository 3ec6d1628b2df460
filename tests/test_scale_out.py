"""Many worker processes on PostgreSQL + S3: every episode scored exactly once, nothing lost
when one is SIGKILLed, a SIGTERMed one finishes its job first, statistics exact at the end."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy import func, select

from service.db.engine import reading
from service.db.models import Event, Job
from service.mcapio.write import write_episode
from tests.conftest import ADMIN_KEY, DEADLINE_S, Live
from tests.factory import episode_bytes
from tests.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
EPISODES = int(os.environ.get("WINNOW_SCALE_EPISODES", "300"))  # 2000+ for a longer soak
WORKERS = 4
OCTET = {"Content-Type": "application/octet-stream"}

pytestmark = pytest.mark.parametrize("settings", ["postgresql+s3"], indirect=True)


def _env(live: Live, **extra: str) -> dict[str, str]:
    return {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "WINNOW_DATA_DIR": str(live.settings.data_dir),
        "WINNOW_DATABASE_URL": live.settings.database_url,
        "WINNOW_BLOB_URL": live.settings.blob_url,
        # Short, so the killed worker's job is taken over soon; long enough that a machine
        # stalled for a second or two (a loaded CI host) does not expire a live worker's lease.
        "WINNOW_LEASE_SECONDS": "5",
        "WINNOW_POLL_SECONDS": "0.1",
        "WINNOW_LOG_LEVEL": "warning",
        **extra,
    }


def _worker(live: Live, **extra: str) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "service", "worker", "--metrics-port", str(port)],
        env=_env(live, **extra),
        cwd=ROOT,
    )
    return proc, f"http://127.0.0.1:{port}"


def _wait(condition: object, what: str, deadline_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + deadline_s
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def _metric(url: str, name: str) -> float:
    try:
        text = httpx.get(f"{url}/metrics", timeout=2).text
    except httpx.HTTPError:
        return -1.0
    total = 0.0
    for line in text.splitlines():
        if line.startswith(name) and not line.startswith("#"):
            total += float(line.rsplit(" ", 1)[1])
    return total


def _episode(i: int) -> bytes:
    n = 30 + i % 50
    t = np.linspace(0, 1, n)[:, None]
    actions = np.sin(2 * np.pi * t * (1 + (i % 7) / 7)) + 1e-3 * i
    buf = io.BytesIO()
    meta = {"dataset": f"fleet{i % 3}", "task": "pick", "success": "true"}
    write_episode(buf, actions=actions, observations=actions[:, :1], metadata=meta)
    return buf.getvalue()


def test_four_workers_score_every_episode_exactly_once(live: Live) -> None:
    files = [_episode(i) for i in range(EPISODES)]
    headers = {"Authorization": f"Bearer {ADMIN_KEY}"}
    # 8 uploads at once beside 4 busy workers on 2 cores: an upload may wait longer than
    # httpx's default 5 s, which this test is not about.
    with httpx.Client(base_url=live.url, headers=headers, timeout=60) as api:
        # Workers start first, so they score while the uploads stream in. The first one blocks
        # inside its first job (tests/slow_scorer.py), so it is certainly holding a lease when
        # it is killed, however fast the others drain the queue.
        marker = live.settings.data_dir.parent / "victim-holds-a-job"
        victim_env = {"WINNOW_SCORERS": "tests.slow_scorer:SLOW", "WINNOW_TEST_MARKER": str(marker)}
        workers = [_worker(live, **victim_env)] + [_worker(live) for _ in range(WORKERS - 1)]
        try:
            for _, url in workers:
                _wait(lambda u=url: _metric(u, "winnow_worker_busy") >= 0, "worker /metrics")
            with ThreadPoolExecutor(8) as pool:
                codes = list(
                    pool.map(lambda b: api.post("/episodes", content=b, headers=OCTET), files)
                )
            assert Counter(r.status_code for r in codes) == {202: EPISODES}
            victim, victim_url = workers[0]
            # SIGKILL one worker while it holds a job; a fresh one joins.
            _wait(marker.exists, "the first worker to hold a job")
            assert _metric(victim_url, "winnow_worker_busy") == 1
            victim.send_signal(signal.SIGKILL)
            victim.wait(DEADLINE_S)
            workers.append(_worker(live))
            # The newcomer is up (its /metrics answers) before anything asks it for health.
            fresh_url = workers[-1][1]
            _wait(lambda: _metric(fresh_url, "winnow_worker_busy") >= 0, "the new worker")

            def done() -> bool:
                with reading(live.runtime.factory) as s:
                    return s.scalar(select(func.count()).where(Job.state == "done")) == EPISODES

            _wait(done, f"{EPISODES} jobs done", deadline_s=600)
            health = [httpx.get(f"{u}/health").json() for p, u in workers if p.poll() is None]
            assert health and all(h["status"] == "ok" for h in health)
        finally:
            for proc, _ in workers:
                if proc.poll() is None:
                    proc.send_signal(signal.SIGTERM)
            for proc, _ in workers:
                proc.wait(DEADLINE_S)
        assert [p.returncode for p, _ in workers[1:]] == [0] * WORKERS  # SIGTERM: clean exit
        with reading(live.runtime.factory) as s:
            scored = Counter(
                s.scalars(select(Event.episode_id).where(Event.kind == "scored")).all()
            )
            states = Counter(s.scalars(select(Job.state)).all())
            retried = s.scalar(select(func.count()).where(Job.attempts > 1))
        assert len(scored) == EPISODES and set(scored.values()) == {1}  # each exactly once
        assert states == {"done": EPISODES}
        assert retried is not None and retried <= 1  # only the job the killed worker held
        # The dataset statistics are exact though 5 processes wrote them concurrently.
        for k in range(3):
            lengths = [30 + i % 50 for i in range(EPISODES) if i % 3 == k]
            rep = api.get(f"/datasets/fleet{k}/report").json()
            assert rep["scored"] == len(lengths)
            assert rep["total_transitions"] == sum(lengths)
            assert rep["length"]["mean"] == pytest.approx(np.mean(lengths), rel=1e-12)


def test_sigterm_lets_the_worker_finish_its_job(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    eid = api.post("/episodes", content=episode_bytes(30), headers=OCTET).json()["id"]
    marker = tmp_path / "started"
    proc, _url = _worker(
        live, WINNOW_SCORERS="tests.slow_scorer:SLOW", WINNOW_TEST_MARKER=str(marker)
    )
    try:
        _wait(marker.exists, "the worker to start the job")
        proc.send_signal(signal.SIGTERM)  # while the job is running
        marker.with_suffix(".release").write_text("go")
        assert proc.wait(DEADLINE_S) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    ep = api.get(f"/episodes/{eid}").json()
    assert ep["status"] == "scored" and ep["metrics"]["slow"]["value"] == 1.0
    with reading(live.runtime.factory) as s:
        job = s.scalars(select(Job)).one()
    assert (job.state, job.attempts) == ("done", 1)

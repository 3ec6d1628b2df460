"""Workers claim scoring jobs in batches and commit their results together; a job that fails,
or whose lease passed to another worker, is treated alone."""

from __future__ import annotations

import httpx
import pytest
from sqlalchemy import select, update

from service.db.engine import reading, transaction
from service.db.models import Episode, Event, Job
from service.jobs import queue
from service.jobs.worker import BATCH_SECONDS, Worker, batch_for
from service.runtime import Runtime
from service.scoring.registry import load_scorers
from tests import hostile
from tests.conftest import Live
from tests.factory import OCTET, episode_bytes


def _episodes(rt: Runtime, n: int) -> list[str]:
    ids = []
    with transaction(rt.factory) as s:
        for i in range(n):
            s.add(Episode(id=f"{i:032d}", sha256=f"{i:064x}", size_bytes=1, dataset="d"))
            queue.enqueue(s, f"{i:032d}", max_attempts=3)
            ids.append(f"{i:032d}")
    return ids


@pytest.mark.unit
def test_batch_size_follows_the_time_jobs_take() -> None:
    assert batch_for(None, 16) == 1  # nothing timed yet
    assert batch_for(BATCH_SECONDS / 10, 16) == 10
    assert batch_for(0.0, 16) == 16  # never more than the setting
    assert batch_for(BATCH_SECONDS * 8, 16) == 1  # a slow (camera) job goes alone


def test_claim_many_takes_scoring_jobs_and_claims_a_task_alone(runtime: Runtime) -> None:
    ids = _episodes(runtime, 3)
    with transaction(runtime.factory) as s:
        queue.enqueue_task(s, "export", {"x": 1}, max_attempts=1)
    more = _episodes_after(runtime, 2)
    with transaction(runtime.factory) as s:
        batch = queue.claim_many(s, "w", 30, 10)
    # Every scoring job, oldest first; the export waits for a claim of its own.
    assert [c.episode_id for c in batch] == ids + more
    assert len({c.started_at for c in batch}) == 1
    with reading(runtime.factory) as s:
        assert set(s.scalars(select(Episode.status))) == {"scoring"}
        assert s.scalar(select(Job.state).where(Job.kind == "export")) == "queued"
    with transaction(runtime.factory) as s:
        alone = queue.claim_many(s, "w", 30, 10)
    assert [c.kind for c in alone] == ["export"]
    with transaction(runtime.factory) as s:
        assert queue.claim_many(s, "w", 30, 10) == []


def _episodes_after(rt: Runtime, n: int) -> list[str]:
    ids = []
    with transaction(rt.factory) as s:
        for i in range(100, 100 + n):
            s.add(Episode(id=f"{i:032d}", sha256=f"{i:064x}", size_bytes=1, dataset="d"))
            queue.enqueue(s, f"{i:032d}", max_attempts=3)
            ids.append(f"{i:032d}")
    return ids


def test_a_batch_finishes_only_the_jobs_still_leased_to_it(runtime: Runtime) -> None:
    _episodes(runtime, 3)
    with transaction(runtime.factory) as s:
        batch = queue.claim_many(s, "a", 30, 3)
        assert len(batch) == 3
        # The second job's lease expired and another worker holds it now.
        s.execute(update(Job).where(Job.id == batch[1].id).values(worker="b"))
    with transaction(runtime.factory) as s:
        assert queue.renew_many(s, [c.id for c in batch], "a", 30) == 2
        won = queue.complete_many(s, [c.id for c in batch], "a", batch[0].started_at)
    assert won == {batch[0].id, batch[2].id}
    with reading(runtime.factory) as s:
        states = {r.id: r.state for r in s.execute(select(Job.id, Job.state))}
    assert states[batch[1].id] == "running" and states[batch[0].id] == "done"


def test_a_batch_scores_together_and_a_bad_file_fails_alone(live: Live, api: httpx.Client) -> None:
    bad = next(c for c in hostile.corpus() if c.expect == "failed")
    good = [
        api.post("/episodes", content=episode_bytes(40, seed=i), headers=OCTET).json()["id"]
        for i in range(4)
    ]
    r = api.post("/episodes", content=bad.data, headers=OCTET)
    assert r.status_code == 202, r.text
    failing = r.json()["id"]
    good.append(
        api.post("/episodes", content=episode_bytes(40, seed=9), headers=OCTET).json()["id"]
    )
    worker = Worker(live.settings, live.runtime.factory, live.runtime.blobs, load_scorers())
    outcomes = worker.run_batch(16)
    assert len(outcomes) == 6
    assert {o.episode_id for o in outcomes if o.ok} == set(good)
    (failed,) = [o for o in outcomes if not o.ok]
    assert failed.episode_id == failing and bad.why.lower() in (failed.error or "").lower()
    for eid in good:
        ep = api.get(f"/episodes/{eid}").json()
        assert ep["status"] == "scored" and ep["decoding"], ep
        with reading(live.runtime.factory) as s:
            row = s.get(Episode, eid)
            assert row is not None
            # The metrics the mixing index judges are on the row too (migration 0022).
            assert (row.length, row.jerk) == (
                ep["metrics"]["length"]["value"],
                ep["metrics"]["jerk_per_s3"]["value"],
            )
    ep = api.get(f"/episodes/{failing}").json()
    assert ep["status"] == "failed" and bad.why.lower() in ep["error"].lower()
    with reading(live.runtime.factory) as s:
        scored = list(s.scalars(select(Event.episode_id).where(Event.kind == "scored")))
    assert sorted(scored) == sorted(good)
    # The mixing index saw every change: the next mix has the good ones, not the failed one.
    mix = api.get("/mix", params={"n": 50, "strategy": "uniform"}).json()
    drawn = {e["episode_id"] for e in mix["entries"]}
    assert drawn and drawn <= set(good)
    assert worker.run_batch(16) == []

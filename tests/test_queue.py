"""Queue semantics on the real database: claim, lease, renew, retry, reap, final failure."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import update

from service.db.engine import transaction
from service.db.models import Episode, Job
from service.jobs import queue
from service.runtime import Runtime
from tests.factory import assert_counter_first, updates_by_transaction


def _episode(rt: Runtime, n: int = 1, max_attempts: int = 3) -> list[str]:
    ids = []
    with transaction(rt.factory) as s:
        for i in range(n):
            e = Episode(id=f"{i:032d}", sha256=f"{i:064x}", size_bytes=1, dataset="d")
            s.add(e)
            s.flush()
            queue.enqueue(s, e.id, max_attempts=max_attempts)
            ids.append(e.id)
    return ids


def _expire_leases(rt: Runtime) -> None:
    past = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)
    with transaction(rt.factory) as s:
        s.execute(update(Job).where(Job.state == "running").values(lease_expires_at=past))


def _state(rt: Runtime, episode_id: str) -> tuple[str, str, int, str | None]:
    with transaction(rt.factory) as s:
        job = s.query(Job).filter_by(episode_id=episode_id).one()
        ep = s.get(Episode, episode_id)
        assert ep is not None
        return job.state, ep.status, job.attempts, ep.error


def test_claims_in_order_and_never_twice(runtime: Runtime) -> None:
    ids = _episode(runtime, 3)
    with transaction(runtime.factory) as s:
        claims = [queue.claim(s, f"w{i}", 30) for i in range(4)]
    assert [c.episode_id if c else None for c in claims] == [*ids, None]
    assert _state(runtime, ids[0])[:2] == ("running", "scoring")


def test_expired_lease_is_reclaimed_and_the_loser_cannot_finish(runtime: Runtime) -> None:
    (eid,) = _episode(runtime)
    with transaction(runtime.factory) as s:
        first = queue.claim(s, "dead", 30)
    _expire_leases(runtime)
    with transaction(runtime.factory) as s:
        second = queue.claim(s, "alive", 30)
    assert first and second and second.id == first.id and second.attempts == 2
    with transaction(runtime.factory) as s:
        assert not queue.renew(s, first.id, "dead", 30)
        assert not queue.complete(s, first.id, "dead")
        assert queue.renew(s, second.id, "alive", 30)
        assert queue.complete(s, second.id, "alive")
    assert _state(runtime, eid)[0] == "done"


def test_transient_failure_retries_with_backoff(runtime: Runtime) -> None:
    (eid,) = _episode(runtime, max_attempts=2)
    with transaction(runtime.factory) as s:
        c = queue.claim(s, "w", 30)
        assert c is not None
        queue.fail(s, c, "w", "database hiccup", permanent=False)
    assert _state(runtime, eid) == ("queued", "queued", 1, None)
    with transaction(runtime.factory) as s:
        assert queue.claim(s, "w", 30) is None  # backing off
        s.execute(update(Job).values(run_after=dt.datetime.now(dt.UTC)))
    with transaction(runtime.factory) as s:
        c = queue.claim(s, "w", 30)
        assert c is not None and c.attempts == 2
        queue.fail(s, c, "w", "database hiccup again", permanent=False)
    assert _state(runtime, eid) == ("failed", "failed", 2, "database hiccup again")


def test_permanent_failure_is_final_at_once(runtime: Runtime) -> None:
    (eid,) = _episode(runtime)
    with transaction(runtime.factory) as s:
        c = queue.claim(s, "w", 30)
        assert c is not None
        queue.fail(s, c, "w", "malformed MCAP: chunk CRC mismatch", permanent=True)
    assert _state(runtime, eid) == ("failed", "failed", 1, "malformed MCAP: chunk CRC mismatch")


def test_reaper_fails_a_job_whose_workers_keep_dying(runtime: Runtime) -> None:
    (eid,) = _episode(runtime, max_attempts=2)
    for _ in range(2):
        with transaction(runtime.factory) as s:
            assert queue.claim(s, "doomed", 30) is not None
        _expire_leases(runtime)
    with transaction(runtime.factory) as s:
        assert queue.claim(s, "w", 30) is None
        assert queue.reap(s) == 1
    state, status, attempts, error = _state(runtime, eid)
    assert (state, status, attempts) == ("failed", "failed", 2)
    assert error is not None and "lease expired" in error
    with transaction(runtime.factory) as s:
        assert queue.counts_by_state(s) == {"failed": 1}


def test_concurrent_claimers_never_share_a_job(runtime: Runtime) -> None:
    import threading

    ids = _episode(runtime, 40)
    claimed: list[str] = []
    lock = threading.Lock()
    errors: list[BaseException] = []

    def claimer(name: str) -> None:
        try:
            while True:
                with transaction(runtime.factory) as s:
                    c = queue.claim(s, name, 30)
                if c is None:
                    return
                with lock:
                    claimed.append(c.episode_id)
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=claimer, args=(f"w{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    assert sorted(claimed) == sorted(ids)  # every job once, none twice


def test_an_id_list_longer_than_a_statement_may_bind(runtime: Runtime) -> None:
    """70,000 ids: past PostgreSQL's 65,535 and SQLite's 32,766 bound parameters."""
    from sqlalchemy import select

    from service.db.engine import reading
    from service.db.idlists import in_ids

    ids = _episode(runtime, 3)
    wanted = [f"x{i:031d}" for i in range(70_000)] + ids[:2]
    with reading(runtime.factory) as s:
        got = s.scalars(select(Episode.id).where(in_ids(Episode.id, wanted))).all()
        few = s.scalars(select(Episode.id).where(in_ids(Episode.id, ids[1:]))).all()
    assert sorted(got) == ids[:2] and sorted(few) == ids[1:]


def test_a_failure_takes_the_counter_before_the_episode_row(runtime: Runtime) -> None:
    """Every write path locks in one order, counter row first, then episode rows
    (service/db/generation.py): a failure that updated the episode and bumped after could
    deadlock with a claim or review bumping the same row and then that episode."""
    ids = _episode(runtime, 3, max_attempts=2)
    with transaction(runtime.factory) as s:
        claims = [queue.claim(s, "w", 30) for _ in ids]
    with updates_by_transaction(runtime.factory.kw["bind"]) as seen:
        for c, permanent in zip(claims, (False, True), strict=False):
            assert c is not None
            with transaction(runtime.factory) as s:
                queue.fail(s, c, "w", "broken", permanent=permanent)
        _expire_leases(runtime)
        with transaction(runtime.factory) as s:
            s.execute(update(Job).where(Job.state == "running").values(attempts=2))
        with transaction(runtime.factory) as s:
            assert queue.reap(s) == 1
    assert_counter_first(seen)
    assert len([t for t in seen if "counters" in t]) == 3
    assert [_state(runtime, e)[:2] for e in ids] == [
        ("queued", "queued"),
        ("failed", "failed"),
        ("failed", "failed"),
    ]

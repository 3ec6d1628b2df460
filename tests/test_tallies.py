"""/metrics reads counts that triggers keep (migration 0020): they must equal a scan of the
tables after any mix of writes, through the service and straight in SQL, on both backends."""

from __future__ import annotations

import importlib
from pathlib import Path

import httpx
from sqlalchemy import case, func, select, text, update

from service.db import migrate
from service.db.engine import make_engine, reading, transaction
from service.db.models import Episode, Job, TallyDelta
from service.observability import tallies
from service.observability.metrics import SCORING_BUCKETS
from tests.conftest import Live
from tests.factory import smooth, upload


def _scan(s: object) -> dict[str, float]:
    """What the tallies must say, counted the slow way (the scrape's queries before 0020)."""
    from sqlalchemy.orm import Session

    assert isinstance(s, Session)
    out: dict[str, float] = {}
    for state, n in s.execute(select(Job.state, func.count()).group_by(Job.state)):
        out[f"jobs:{state}"] = float(n)
    for status, n in s.execute(select(Episode.status, func.count()).group_by(Episode.status)):
        out[f"episodes:{status}"] = float(n)
    out["stored_bytes"] = float(
        s.scalar(select(func.coalesce(func.sum(Episode.size_bytes), 0))) or 0
    )
    done = (Job.state == "done") & (Job.kind == "score")
    d = Job.duration_s
    bucket = case(*[(d <= b, f"scoring:le:{b!r}") for b in SCORING_BUCKETS], else_="scoring:le:inf")
    for name, n in s.execute(select(bucket, func.count()).where(done).group_by(bucket)):
        out[name] = float(n)
    total = s.scalar(select(func.sum(d)).where(done))
    if total is not None:
        out["scoring:sum"] = float(total)
    return out


def _tallies(s: object) -> dict[str, float]:
    from sqlalchemy.orm import Session

    assert isinstance(s, Session)
    return {name: v for name, v in tallies.read(s)[0].items() if abs(v) > 1e-9}


def _same(live: Live) -> None:
    with reading(live.runtime.factory) as s:
        want, got = _scan(s), _tallies(s)
    want = {k: v for k, v in want.items() if abs(v) > 1e-9}
    assert set(got) == set(want), (got, want)
    for k, v in want.items():
        assert abs(got[k] - v) <= 1e-6 * max(1.0, abs(v)), (k, got[k], v)


def test_tallies_equal_a_scan_after_every_kind_of_write(live: Live, api: httpx.Client) -> None:
    ids = [upload(api, smooth(30 + i, seed=i), dataset="t") for i in range(5)]
    _same(live)  # queued
    live.drain()
    _same(live)  # scored, jobs done with durations
    assert api.post("/datasets/t/rescore").status_code == 202
    _same(live)
    live.drain()
    assert api.delete(f"/episodes/{ids[0]}").status_code in (200, 204)
    _same(live)
    # Folding moves the deltas into the totals and changes nothing they add up to.
    with transaction(live.runtime.factory) as s:
        tallies.fold(s)
    with reading(live.runtime.factory) as s:
        assert s.scalar(select(func.count()).select_from(TallyDelta)) == 0
    _same(live)
    upload(api, smooth(44, seed=9), dataset="t")
    live.drain()
    _same(live)  # new deltas on top of folded totals
    # Straight in SQL: states, kinds and durations changed, a duration gone, rows deleted.
    with transaction(live.runtime.factory) as s:
        some = s.scalars(select(Job.id).order_by(Job.id).limit(3)).all()
        s.execute(update(Job).where(Job.id == some[0]).values(duration_s=None))
        s.execute(update(Job).where(Job.id == some[1]).values(state="failed"))
        s.execute(update(Job).where(Job.id == some[2]).values(kind="export", duration_s=7.5))
        s.execute(update(Episode).where(Episode.id == ids[1]).values(status="failed"))
        s.execute(update(Episode).where(Episode.id == ids[2]).values(size_bytes=12345))
        s.execute(text("DELETE FROM jobs WHERE id = :i"), {"i": some[1]})
    _same(live)
    text_ = api.get("/metrics").text
    with reading(live.runtime.factory) as s:
        done = int(s.scalar(select(func.count()).where(Job.state == "done")) or 0)
    assert f'winnow_jobs{{state="done"}} {float(done)}' in text_


def test_the_migration_counts_what_was_there(tmp_path: Path) -> None:
    """A database with jobs and episodes from before 0020 starts with exact tallies."""
    engine = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    try:
        migrate.upgrade(engine, "0019")
        from sqlalchemy.orm import Session

        with Session(engine) as s:  # rows as the service wrote them before 0020
            s.execute(  # the columns of 0019 (the model has more since)
                text(
                    "INSERT INTO episodes (id, sha256, size_bytes, dataset, task, embodiment, "
                    "robot_id, extra, status, created_at, change_seq) VALUES ('e1', :h, 100, "
                    "'d', '', '', '', '{}', 'scored', '2026-01-01 00:00:00', 0)"
                ),
                {"h": "a" * 64},
            )
            for state, dur in [("done", 0.07), ("done", None), ("queued", None)]:
                s.add(Job(episode_id="e1", kind="score", state=state, duration_s=dur))
            s.commit()
        migrate.upgrade(engine)
        with Session(engine) as s:
            assert _tallies(s) == {k: v for k, v in _scan(s).items() if v}
            assert _tallies(s)["scoring:le:0.1"] == 1.0
    finally:
        engine.dispose()


def test_the_migration_buckets_are_the_scrapes() -> None:
    mod = importlib.import_module("migrations.versions.0020_tallies")
    assert mod.BUCKETS == SCORING_BUCKETS

"""Housekeeping that scale needs: the events' retention window and the orphan-blob sweep, on
both backends."""

from __future__ import annotations

import datetime as dt
import hashlib

import httpx
from sqlalchemy import update

from service.db.engine import transaction
from service.db.models import Event
from service.events import repository as events
from service.events import service as event_service
from service.storage.orphans import sweep
from tests.conftest import Live
from tests.factory import OCTET, episode_bytes, stored_blobs


def _emit(live: Live, k: int) -> None:
    with transaction(live.runtime.factory) as s:
        for i in range(k):
            events.emit(s, "uploaded", f"{i:032x}", "d", size_bytes=i)


def test_events_are_kept_for_a_window_and_older_resumes_are_told(
    live: Live, api: httpx.Client
) -> None:
    _emit(live, 30)
    with transaction(live.runtime.factory) as s:  # the first ten are ten days old
        s.execute(
            update(Event)
            .where(Event.id <= 10)
            .values(created_at=dt.datetime.now(dt.UTC) - dt.timedelta(days=10))
        )
    # By age: the window is 7 days by default.
    assert event_service.prune(live.runtime) == 10
    assert event_service.prune(live.runtime) == 0  # nothing more to do
    # By count: keep the newest 12.
    with transaction(live.runtime.factory) as s:
        assert events.prune(s, older_than=dt.datetime.now(dt.UTC) - dt.timedelta(days=7),
                            keep=12) == 8  # fmt: skip
    r = api.get("/events", params={"since": 5})
    assert r.status_code == 410
    error = r.json()["error"]
    assert error["code"] == "gone" and error["detail"]["oldest_resumable_after"] == 18
    assert "?since=18" in error["message"] and "WINNOW_EVENT_RETENTION_COUNT" in error["message"]
    r = api.get("/events", headers={"Last-Event-ID": "3"})
    assert r.status_code == 410
    with api.stream("GET", "/events", params={"since": 18}) as ok:  # what is kept: streams
        assert ok.status_code == 200
        for line in ok.iter_lines():
            if line.startswith("id: "):
                assert line == "id: 19"
                break
    # A worker applies the window as it reaps: five more events, then aged past it.
    _emit(live, 5)
    with transaction(live.runtime.factory) as s:
        s.execute(
            update(Event)
            .where(Event.id <= 25)
            .values(created_at=dt.datetime.now(dt.UTC) - dt.timedelta(days=8))
        )
    live.drain()
    with transaction(live.runtime.factory) as s:
        assert events.pruned_through(s) == 25
        assert [e.id for e in events.after(s, 0, limit=100)] == list(range(26, 36))


def test_the_sweep_removes_orphan_blobs_only(live: Live, api: httpx.Client) -> None:
    kept = episode_bytes(30, seed=1)
    assert api.post("/episodes", content=kept, headers=OCTET).status_code == 202
    # An orphan: published, but the process died before its rows were committed.
    orphan = episode_bytes(31, seed=2)
    staged = live.runtime.blobs.stage()
    staged.write(orphan)
    staged.commit(hashlib.sha256(orphan).hexdigest())
    # Another one whose upload then completes: its row names it before the sweep looks.
    late = episode_bytes(32, seed=3)
    staged = live.runtime.blobs.stage()
    staged.write(late)
    staged.commit(hashlib.sha256(late).hexdigest())
    assert api.post("/episodes", content=late, headers=OCTET).status_code == 202
    before = stored_blobs(live)
    young = sweep(live.runtime, grace_s=3600)
    assert (young.checked, young.young, young.removed) == (3, 1, [])
    dry = sweep(live.runtime, grace_s=0, dry_run=True)
    assert dry.removed == [hashlib.sha256(orphan).hexdigest()]
    assert stored_blobs(live) == before
    done = sweep(live.runtime, grace_s=0)
    assert done.removed == [hashlib.sha256(orphan).hexdigest()]
    assert not live.runtime.blobs.exists(hashlib.sha256(orphan).hexdigest())
    for data in (kept, late):
        assert live.runtime.blobs.exists(hashlib.sha256(data).hexdigest())
    assert sweep(live.runtime, grace_s=0).removed == []

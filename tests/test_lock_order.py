"""Writers that meet on one episode on PostgreSQL take their locks in one order, so none of them
deadlocks: job rows, then the eligibility counter row, then episode rows (a foreign key's share
lock included), then everything else (service/db/generation.py).

Each test pauses one writer at the point where it holds its first locks, starts the other in a
thread, waits until PostgreSQL shows that one waiting on a lock, and lets the first go on. Both
writers draw the same counter row (the `stripe` fixture), the case where the order matters most.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text

import service.episodes.editing as editing_module
from service.curation import repository as reviews
from service.db import generation
from service.db.engine import reading, transaction
from service.db.models import Episode
from service.events.repository import emit
from service.jobs import queue
from tests.conftest import Live
from tests.factory import smooth, upload

POSTGRES = pytest.mark.parametrize("settings", ["postgresql+s3"], indirect=True)


@pytest.fixture
def same_row(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(generation, "_pick", lambda n: 0)


@pytest.fixture
def waiting(live: Live) -> Iterator[Callable[[], None]]:
    """Returns once another backend of this database waits on a lock (or fails after 20 s)."""
    engine = create_engine(live.settings.database_url)

    def wait() -> None:
        deadline = time.monotonic() + 20
        with engine.connect() as conn:
            while not conn.scalar(text("SELECT count(*) FROM pg_locks WHERE NOT granted")):
                if time.monotonic() > deadline:
                    raise AssertionError("the other writer never waited on a lock")
                time.sleep(0.02)  # polling a condition with a deadline, not a fixed sleep

    yield wait
    engine.dispose()


class _Other:
    """A request run in a thread; its response (or error) read after `join`."""

    def __init__(self, live: Live, call: Callable[[httpx.Client], httpx.Response]) -> None:
        self.response: httpx.Response | None = None
        self.error: BaseException | None = None

        def run() -> None:
            try:
                with live.client() as c:
                    self.response = call(c)
            except BaseException as exc:  # reported by the test, not lost in the thread
                self.error = exc

        self.thread = threading.Thread(target=run)

    def join(self) -> httpx.Response:
        self.thread.join(60)
        assert not self.thread.is_alive()
        assert self.error is None, self.error
        assert self.response is not None
        return self.response


@POSTGRES
def test_a_review_racing_the_deletion_of_its_episode_is_a_404_not_a_deadlock(
    live: Live, api: httpx.Client, same_row: None, waiting: Callable[[], None], monkeypatch: Any
) -> None:
    """The deletion holds the counter row when the review arrives. A review that inserted its
    row first (a share lock on the episode) and then waited for the counter would deadlock with
    the deletion's DELETE of the episode."""
    eid = upload(api, smooth(30), dataset="a")
    others: list[_Other] = []

    def emit_then_race(s: Any, kind: str, *args: Any, **kw: Any) -> None:
        emit(s, kind, *args, **kw)
        if kind == "deleted" and not others:
            review = _Other(
                live, lambda c: c.post(f"/episodes/{eid}/review", json={"verdict": "keep"})
            )
            others.append(review)
            review.thread.start()
            waiting()  # the review waits for the counter row this deletion holds

    monkeypatch.setattr(editing_module, "emit", emit_then_race)
    gone = api.delete(f"/episodes/{eid}", params={"note": "race"})
    assert gone.status_code == 200, gone.text
    r = others[0].join()
    assert r.status_code == 404, r.text
    assert api.get(f"/episodes/{eid}").status_code == 404


@POSTGRES
def test_a_worker_finishing_an_episode_being_deleted_does_not_deadlock(
    live: Live, api: httpx.Client, same_row: None, waiting: Callable[[], None], monkeypatch: Any
) -> None:
    """The worker holds its job row when the deletion arrives. A deletion that took the counter
    and the episode first would wait for the job row (the cascade), while the worker waits for
    the episode (its metrics' foreign key) or the counter."""
    eid = upload(api, smooth(30), dataset="a")
    complete = queue.complete_many
    others: list[_Other] = []

    def complete_then_race(*args: Any, **kw: Any) -> set[int]:
        won = complete(*args, **kw)
        if not others:
            deletion = _Other(live, lambda c: c.delete(f"/episodes/{eid}", params={"note": "x"}))
            others.append(deletion)
            deletion.thread.start()
            waiting()  # the deletion waits for something this worker holds
        return won

    monkeypatch.setattr(queue, "complete_many", complete_then_race)
    assert live.drain() == 1
    gone = others[0].join()
    assert gone.status_code == 200, gone.text
    assert api.get(f"/episodes/{eid}").status_code == 404
    monkeypatch.undo()
    assert live.drain() == 0


def test_a_bulk_review_skips_an_episode_deleted_after_it_was_matched(
    live: Live, api: httpx.Client
) -> None:
    """The rows of a bulk review are matched, then stamped and checked: one deleted between the
    two gets no review (its foreign key would fail), and the others do."""
    ids = [upload(api, smooth(30, seed=i), dataset="a") for i in range(2)]
    with reading(live.runtime.factory) as s:
        matched = [s.get(Episode, eid) for eid in ids]
        s.expunge_all()
    assert api.delete(f"/episodes/{ids[0]}", params={"note": "x"}).status_code == 200
    with transaction(live.runtime.factory) as s:
        rows = reviews.add_many(s, [e for e in matched if e], "keep", "", "someone")
        assert [r.episode_id for r in rows] == [ids[1]]
    assert [r["verdict"] for r in api.get(f"/episodes/{ids[1]}/reviews").json()] == ["keep"]

"""`GET /events`: episode changes as server-sent events, resumable with Last-Event-ID."""

from __future__ import annotations

import json
import time

import httpx
import numpy as np

from tests.conftest import DEADLINE_S, Live
from tests.factory import smooth, upload


def read_events(client: httpx.Client, want: int, **kwargs: object) -> list[dict[str, object]]:
    """Read until `want` events arrived (or the deadline passed)."""
    events: list[dict[str, object]] = []
    current: dict[str, object] = {}
    deadline = time.monotonic() + DEADLINE_S
    with client.stream("GET", "/events", timeout=DEADLINE_S, **kwargs) as r:  # type: ignore[arg-type]
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("id: "):
                current["id"] = int(line[4:])
            elif line.startswith("event: "):
                current["event"] = line[7:]
            elif line.startswith("data: "):
                current["data"] = json.loads(line[6:])
            elif line == "" and current:
                events.append(current)
                current = {}
                if len(events) >= want:
                    break
            assert time.monotonic() < deadline, "timed out waiting for events"
    return events


def test_event_stream_and_resume(live: Live, api: httpx.Client) -> None:
    bad = smooth(30)
    bad[0, 0] = np.nan
    eid = upload(api, bad, dataset="ev")
    live.drain()
    api.post(f"/episodes/{eid}/review", json={"verdict": "keep"})
    events = read_events(api, 4, params={"since": 0})
    assert [e["event"] for e in events] == ["uploaded", "scored", "flagged", "reviewed"]
    assert all(e["data"]["episode_id"] == eid for e in events)  # type: ignore[index]
    assert events[2]["data"]["reasons"] == ["nan_or_inf"]  # type: ignore[index]
    resumed = read_events(api, 2, headers={"Last-Event-ID": str(events[1]["id"])})
    assert [e["event"] for e in resumed] == ["flagged", "reviewed"]


def test_event_stream_needs_a_reader_key(live: Live) -> None:
    with live.client(None) as anon:
        assert anon.get("/events").status_code == 401
    with live.client(live.key("robot")) as robot:
        assert robot.get("/events").status_code == 403

"""Reads: one episode, download with Range, listing with filters and keyset pages, metrics."""

from __future__ import annotations

import httpx

from tests.conftest import Live
from tests.factory import episode_bytes

OCTET = {"Content-Type": "application/octet-stream"}


def _upload(api: httpx.Client, data: bytes, **params: str) -> str:
    r = api.post("/episodes", content=data, headers=OCTET, params=params)
    assert r.status_code == 202, r.text
    episode_id: str = r.json()["id"]
    return episode_id


def test_download_whole_and_ranges(api: httpx.Client) -> None:
    data = episode_bytes(100)
    eid = _upload(api, data)
    whole = api.get(f"/episodes/{eid}/mcap")
    assert whole.status_code == 200 and whole.content == data
    assert whole.headers["accept-ranges"] == "bytes"
    part = api.get(f"/episodes/{eid}/mcap", headers={"Range": "bytes=10-19"})
    assert part.status_code == 206 and part.content == data[10:20]
    assert part.headers["content-range"] == f"bytes 10-19/{len(data)}"
    assert api.get(f"/episodes/{eid}/mcap", headers={"Range": "bytes=-8"}).content == data[-8:]
    assert api.get(f"/episodes/{eid}/mcap", headers={"Range": "bytes=100-"}).content == data[100:]
    bad = api.get(f"/episodes/{eid}/mcap", headers={"Range": f"bytes={len(data)}-"})
    assert bad.status_code == 416 and bad.headers["content-range"] == f"bytes */{len(data)}"
    assert api.get("/episodes/nope/mcap").status_code == 404


def test_get_unknown_episode_is_a_json_404(api: httpx.Client) -> None:
    r = api.get("/episodes/0000")
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"


def test_listing_filters_and_keyset_pagination(live: Live, api: httpx.Client) -> None:
    ids = [
        _upload(
            api,
            episode_bytes(5 + i, seed=i),
            dataset="a" if i % 2 else "b",
            success="true" if i % 3 == 0 else "false",
        )
        for i in range(7)
    ]
    seen: list[str] = []
    cursor = None
    while True:
        params = {"limit": 3, **({"cursor": cursor} if cursor else {})}
        page = api.get("/episodes", params=params).json()
        seen += [e["id"] for e in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == ids  # ids are time-ordered: upload order
    only_a = api.get("/episodes", params={"dataset": "a"}).json()["items"]
    assert {e["dataset"] for e in only_a} == {"a"} and len(only_a) == 3
    both = api.get("/episodes", params={"dataset": "a,b", "success": "true"}).json()["items"]
    assert [e["id"] for e in both] == [ids[0], ids[3], ids[6]]
    live.drain()
    scored = api.get("/episodes", params={"status": "scored", "limit": 1}).json()
    assert scored["items"][0]["metrics"]["length"]["value"] == 5
    r = api.get("/episodes", params={"limit": 0})
    assert r.status_code == 422 and r.json()["error"]["code"] == "validation_error"


def test_dataset_topic_mapping_drives_scoring(live: Live, api: httpx.Client) -> None:
    # A dataset with neither episodes nor a stored config is unknown, not "the defaults".
    assert api.get("/datasets/arms/config").status_code == 404
    r = api.put(
        "/datasets/arms/config", json={"action_topic": "/joint_commands", "action_field": "data"}
    )
    assert r.status_code == 200 and r.json()["action_topic"] == "/joint_commands"
    assert api.get("/datasets/arms/config").json()["action_topic"] == "/joint_commands"
    eid = _upload(api, episode_bytes(12, action_topic="/joint_commands"), dataset="arms")
    live.drain()
    ep = api.get(f"/episodes/{eid}").json()
    assert ep["status"] == "scored" and ep["metrics"]["length"]["value"] == 12


def test_health_and_metrics(live: Live, api: httpx.Client) -> None:
    anonymous = live.client(None)
    health = anonymous.get("/health")
    assert health.status_code == 200 and health.json()["checks"] == {
        "database": "ok",
        "blobs": "ok",
    }
    data = episode_bytes(20)
    _upload(api, data)
    api.post("/episodes", content=data, headers=OCTET)
    api.post("/episodes", content=b"nope", headers=OCTET)
    live.drain()
    text = api.get("/metrics").text
    assert 'winnow_uploads_total{result="accepted"} 1.0' in text
    assert 'winnow_uploads_total{result="duplicate"} 1.0' in text
    assert 'winnow_uploads_total{result="rejected"} 1.0' in text
    assert f"winnow_upload_bytes_total {float(len(data))}" in text
    assert 'winnow_jobs{state="done"} 1.0' in text
    assert "winnow_scoring_duration_seconds_count 1.0" in text


def test_openapi_docs_are_served(api: httpx.Client) -> None:
    assert api.get("/docs").status_code == 200
    spec = api.get("/openapi.json").json()
    assert "/episodes" in spec["paths"] and "/episodes/{episode_id}/mcap" in spec["paths"]

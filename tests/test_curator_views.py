"""The API the curator UI stands on: whoami, reason texts, verdicts on pages, histograms."""

from __future__ import annotations

import httpx
import numpy as np

from service.episodes.flags import BUILTIN_REASONS
from tests.conftest import Live
from tests.factory import smooth, upload


def test_whoami_answers_every_valid_key_with_its_permissions(live: Live) -> None:
    for role, perms in [
        ("robot", ["upload"]),
        ("trainer", ["read"]),
        ("curator", ["read", "review"]),
    ]:
        me = live.client(live.key(role)).get("/whoami")
        assert me.status_code == 200
        assert me.json()["role"] == role and me.json()["permissions"] == perms
    assert live.client(None).get("/whoami").status_code == 401
    assert live.client("wn_0123456789abcdef_nope").get("/whoami").status_code == 401


def test_flag_reasons_explain_every_builtin_reason(api: httpx.Client) -> None:
    texts = api.get("/flags/reasons").json()
    assert set(texts) >= BUILTIN_REASONS
    assert all(len(texts[r]) > 20 for r in BUILTIN_REASONS)


def test_pages_carry_the_verdict_and_filter_on_review(live: Live, api: httpx.Client) -> None:
    bad = smooth(30)
    bad[4, 0] = np.nan
    flagged = [upload(api, bad, dataset="r", robot_id=f"r{i}") for i in range(3)]
    live.drain()
    api.post(f"/episodes/{flagged[0]}/review", json={"verdict": "keep"})
    api.post(f"/episodes/{flagged[1]}/review", json={"verdict": "keep"})
    api.post(f"/episodes/{flagged[1]}/review", json={"verdict": "drop"})  # the latest counts
    page = api.get("/episodes", params={"flagged": "true", "dataset": "r"}).json()["items"]
    assert {e["id"]: e["verdict"] for e in page} == {
        flagged[0]: "keep",
        flagged[1]: "drop",
        flagged[2]: None,
    }
    todo = api.get("/episodes", params={"flagged": "true", "reviewed": "false"}).json()["items"]
    assert [e["id"] for e in todo] == [flagged[2]]
    done = api.get("/episodes", params={"reviewed": "true"}).json()["items"]
    assert [e["id"] for e in done] == flagged[:2]
    assert api.get(f"/episodes/{flagged[1]}").json()["verdict"] == "drop"


def test_report_histograms_count_every_scored_episode(live: Live, api: httpx.Client) -> None:
    for i in range(12):
        upload(api, smooth(40 + 5 * i, seed=i), dataset="h")
    live.drain()
    rep = api.get("/datasets/h/report").json()
    length, jerk = rep["histograms"]["length"], rep["histograms"]["jerk"]
    assert sum(length["counts"]) == sum(jerk["counts"]) == rep["scored"] == 12
    assert len(length["edges"]) == len(length["counts"]) + 1
    assert (
        length["edges"][0] == rep["length"]["min"] and length["edges"][-1] == rep["length"]["max"]
    )
    assert length["sigmas"] == 3 and jerk["sigmas"] == 2
    assert length["upper"] == length["mean"] + 3 * length["std"]


def test_spot_checks_are_listed_newest_first(live: Live, api: httpx.Client) -> None:
    for i in range(10):
        upload(api, smooth(30, seed=i), dataset="s")
    live.drain()
    first = api.post("/datasets/s/spot-checks", json={"fraction": 0.2, "seed": 1}).json()
    second = api.post("/datasets/s/spot-checks", json={"fraction": 0.5, "seed": 2}).json()
    listed = api.get("/datasets/s/spot-checks").json()
    assert [c["id"] for c in listed] == [second["id"], first["id"]]
    assert listed[0]["total"] == 5 and listed[1]["total"] == 2
    assert api.get("/datasets/none/spot-checks").json() == []


def _ids(api: httpx.Client, **params: str) -> set[str]:
    r = api.get("/episodes", params=params)
    assert r.status_code == 200, r.text
    return {e["id"] for e in r.json()["items"]}


def test_every_episode_filter(live: Live, api: httpx.Client) -> None:
    a = upload(api, smooth(30), dataset="f1", embodiment="franka", robot_id="r1", task="pick")
    # Another motion (the same one again would be a near-duplicate of a, and flagged).
    b = upload(
        api, smooth(31, seed=1), dataset="f1", embodiment="ur5", robot_id="r2", success="false"
    )
    c = upload(api, smooth(3), dataset="f2", embodiment="franka", robot_id="r1", success="")
    assert _ids(api, status="queued") == {a, b, c}
    live.drain()
    after_first = api.get(f"/episodes/{b}").json()["created_at"]
    assert _ids(api, status="scored") == {a, b, c} and _ids(api, status="queued") == set()
    assert _ids(api, dataset="f2") == {c} and _ids(api, dataset="f1,f2") == {a, b, c}
    assert _ids(api, embodiment="franka") == {a, c}
    assert _ids(api, robot_id="r2") == {b}
    assert _ids(api, task="pick") == {a}
    assert _ids(api, success="true") == {a}
    assert _ids(api, success="false") == {b}
    assert _ids(api, success="unknown") == {c}
    assert _ids(api, created_after=after_first) == {b, c}
    assert _ids(api, created_before=after_first) == {a}
    assert _ids(api, flagged="true") == {c} and _ids(api, flagged="false") == {a, b}
    assert _ids(api, reason="too_short") == {c} and _ids(api, reason="high_jerk") == set()
    assert _ids(api, reason="too_short", dataset="f1") == set()
    assert _ids(api, embodiment="franka", flagged="false") == {a}
    by_length = api.get("/episodes", params={"sort": "length"}).json()["items"]
    assert [e["id"] for e in by_length] == [c, a, b]
    assert api.get("/episodes", params={"reason": "nonsense"}).status_code == 422
    assert api.get("/episodes", params={"sort": "length", "cursor": "x"}).status_code == 400
    assert api.get("/episodes", params={"sort": "colour"}).status_code == 422

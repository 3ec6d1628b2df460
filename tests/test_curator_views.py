"""The API the curator UI stands on: whoami, reason texts, verdicts on pages, histograms."""

from __future__ import annotations

import httpx
import numpy as np

from service.episodes.flags import BUILTIN_REASONS
from tests.conftest import Live
from tests.test_scoring_flow import smooth, upload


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

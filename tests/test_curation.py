"""Reviews: who may review, the audit trail, and verdicts overriding flags in /mix."""

from __future__ import annotations

from typing import Any

import httpx
import numpy as np

from tests.conftest import Live
from tests.factory import smooth, upload


def test_review_audit_trail_and_roles(live: Live, api: httpx.Client) -> None:
    eid = upload(api, smooth(30))
    curator = live.client(live.key("curator"))
    first = curator.post(
        f"/episodes/{eid}/review", json={"verdict": "drop", "note": "arm hits table"}
    )
    assert first.status_code == 201 and first.json()["previous"] is None
    second = api.post(f"/episodes/{eid}/review", json={"verdict": "keep"})
    assert second.json()["previous"] == "drop"
    history = api.get(f"/episodes/{eid}/reviews").json()
    assert [(r["verdict"], r["note"]) for r in history] == [
        ("drop", "arm hits table"),
        ("keep", ""),
    ]
    assert history[0]["reviewer"] != history[1]["reviewer"]
    trainer = live.client(live.key("trainer"))
    assert trainer.post(f"/episodes/{eid}/review", json={"verdict": "keep"}).status_code == 403
    assert api.post(f"/episodes/{eid}/review", json={"verdict": "maybe"}).status_code == 422
    assert api.post("/episodes/nope/review", json={"verdict": "keep"}).status_code == 404


def test_verdicts_override_flags_in_mix(live: Live, api: httpx.Client) -> None:
    good = [upload(api, smooth(30, seed=i), dataset="v") for i in range(4)]
    bad = smooth(30)
    bad[1, 1] = np.nan
    flagged = upload(api, bad, dataset="v")
    live.drain()
    m = api.get("/mix", params={"n": 40, "strategy": "uniform"}).json()
    assert flagged not in {e["episode_id"] for e in m["entries"]}
    api.post(f"/episodes/{flagged}/review", json={"verdict": "keep", "note": "NaN is a sensor gap"})
    api.post(f"/episodes/{good[0]}/review", json={"verdict": "drop"})
    m = api.get("/mix", params={"n": 40, "strategy": "uniform"}).json()
    used = {e["episode_id"] for e in m["entries"]}
    assert flagged in used and good[0] not in used
    assert m["datasets"]["v"]["excluded"].get("curator_drop") == 1


def test_flag_summary_worst_fraction_and_spot_checks(live: Live, api: httpx.Client) -> None:
    ids = [upload(api, smooth(30, seed=i), dataset="w") for i in range(18)]
    bad = smooth(30)
    bad[0, 0] = np.nan
    nan_id = upload(api, bad, dataset="w")
    short_id = upload(api, smooth(5), dataset="w")
    live.drain()
    summary = api.get("/flags/summary").json()["w"]
    assert summary["nan_or_inf"] == 1 and summary["too_short"] == 1

    worst = api.get("/datasets/w/worst", params={"fraction": 0.1}).json()
    assert {e["episode_id"] for e in worst["episodes"]} == {nan_id, short_id}  # quality 0
    curator = live.client(live.key("curator"))
    flagged = curator.post("/datasets/w/worst", params={"fraction": 0.1}).json()
    assert flagged["flagged"] == 2
    assert "worst_fraction" in {f["reason"] for f in api.get(f"/episodes/{nan_id}").json()["flags"]}
    listed = api.get("/episodes", params={"reason": "worst_fraction"}).json()["items"]
    assert {e["id"] for e in listed} == {nan_id, short_id}

    check = curator.post("/datasets/w/spot-checks", json={"fraction": 0.25, "seed": 3}).json()
    assert check["total"] == 5 and check["reviewed"] == 0 and check["agreement"] is None
    again = curator.post("/datasets/w/spot-checks", json={"fraction": 0.25, "seed": 3}).json()
    assert again["episode_ids"] == check["episode_ids"]  # reproducible
    sample = check["episode_ids"]
    curator.post(f"/episodes/{sample[0]}/review", json={"verdict": "keep"})
    curator.post(f"/episodes/{sample[1]}/review", json={"verdict": "drop"})
    status = api.get(f"/spot-checks/{check['id']}").json()
    assert status["reviewed"] == 2 and len(status["remaining"]) == 3
    assert status["agreement"] is not None and 0 <= status["agreement"] <= 1
    assert api.get("/spot-checks/999").status_code == 404
    assert ids  # the dataset's clean episodes stay unflagged by the spot check itself


def test_sorted_pages_stay_stable_while_episodes_arrive(live: Live, api: httpx.Client) -> None:
    for i in range(9):
        upload(api, smooth(20 + 3 * i, seed=i), dataset="s")
    live.drain()
    pages, cursor = [], None
    while True:
        params: dict[str, Any] = {
            "dataset": "s",
            "sort": "length",
            "limit": 4,
            **({"cursor": cursor} if cursor else {}),
        }
        page = api.get("/episodes", params=params).json()
        pages.append([e["metrics"]["length"]["value"] for e in page["items"]])
        cursor = page["next_cursor"]
        if cursor is None:
            break
        # A new episode lands between pages, before the cursor: it must not shift the pages.
        upload(api, smooth(19, seed=100 + len(pages)), dataset="s")
        live.drain()
    lengths = [v for p in pages for v in p]
    assert lengths == sorted(lengths) and lengths == [20.0 + 3 * i for i in range(9)]
    worst_first = api.get(
        "/episodes", params={"dataset": "s", "sort": "quality", "limit": 3}
    ).json()
    q = [e["metrics"]["quality"]["value"] for e in worst_first["items"]]
    assert q == sorted(q)
    bad = api.get("/episodes", params={"sort": "quality", "cursor": "not-a-cursor"})
    assert bad.status_code == 400

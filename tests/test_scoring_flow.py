"""Scoring through the real service: flags with reasons, live relative rules, policy re-scores,
reports, normalisation and comparison."""

from __future__ import annotations

import httpx
import numpy as np

from service.mcapio.write import ExtraTopic
from service.scoring.core import kept_failure
from tests.conftest import Live
from tests.factory import reasons, smooth, upload


def test_scoring_time_flags_with_reasons(live: Live, api: httpx.Client) -> None:
    good = upload(api, smooth(60), obs=smooth(60, 5, seed=1))
    nan = smooth(60)
    nan[10, 1] = np.nan
    bad_nan = upload(api, nan)
    short = upload(api, smooth(5))
    placeholder = upload(api, smooth(40, seed=2), task="TODO")
    frozen = upload(api, np.ones((60, 3)))
    zeros = upload(api, np.zeros((60, 3)), obs=smooth(60, seed=3))
    stalls = smooth(60, seed=4)
    stalls[20:50] = stalls[20]  # 30 equal rows at 10 Hz: 2.9 s without change
    stalled = upload(api, stalls)
    live.drain()
    assert reasons(api, good) == {}
    ep = api.get(f"/episodes/{good}").json()
    assert ep["metrics"]["rate_hz"]["value"] == 10.0 and ep["metrics"]["quality"]["value"] > 0.5
    flag = reasons(api, bad_nan)["nan_or_inf"]
    assert flag["value"] == 1 and flag["scorer_version"] == "core 8.p1"
    assert flag["detail"] == "1 NaN/Inf value in 1 step of the action stream, the first at step 10"
    assert api.get(f"/episodes/{bad_nan}").json()["metrics"]["quality"]["value"] == 0
    assert reasons(api, short)["too_short"]["threshold"] == 10
    assert "placeholder" in reasons(api, placeholder)["bad_instruction"]["detail"]
    # A flag says in words what it found, not only a value against a threshold.
    assert reasons(api, frozen)["frozen_stream"]["detail"] == (
        "the action stream never changes (held at [1, 1, 1])"
    )
    assert reasons(api, zeros)["frozen_stream"]["detail"] == (
        "the action stream never changes (all zeros)"
    )
    detail = reasons(api, stalled)["frozen_stream"]["detail"]
    assert detail == "the action stream stops changing for 2.9 s (the policy allows 2 s)"
    assert reasons(api, short)["too_short"]["detail"] == (
        "5 steps; the dataset's policy wants at least 10"
    )

    flagged = api.get("/episodes", params={"flagged": "true"}).json()["items"]
    assert {e["id"] for e in flagged} == {bad_nan, short, placeholder, frozen, zeros, stalled}
    only = api.get("/episodes", params={"reason": "too_short,nan_or_inf"}).json()["items"]
    assert {e["id"] for e in only} == {bad_nan, short}
    clean = api.get("/episodes", params={"flagged": "false"}).json()["items"]
    assert [e["id"] for e in clean] == [good]
    r = api.get("/episodes", params={"reason": "too_shrt"})
    assert r.status_code == 422 and "too_short" in r.json()["error"]["message"]


def test_static_topic_at_time_zero_does_not_stretch_duration(live: Live, api: httpx.Client) -> None:
    tf_static = ExtraTopic("/tf_static", "tf", "jsonschema", b"{}", "json", b"{}", once_at_ns=0)
    times = (5_000_000_000 + np.arange(30) * 20_000_000).astype(np.int64)  # starts at 5 s
    eid = upload(api, smooth(30), times=times, extra=[tf_static])
    live.drain()
    metrics = api.get(f"/episodes/{eid}").json()["metrics"]
    assert metrics["duration_s"]["value"] == 29 * 0.02
    assert metrics["rate_hz"]["value"] == 50.0


def test_relative_outliers_follow_the_dataset_as_it_grows(live: Live, api: httpx.Client) -> None:
    for i in range(14):
        upload(api, smooth(50 + (i % 3), seed=i), dataset="s")
    long_one = upload(api, smooth(80, seed=99), dataset="s")
    live.drain()
    assert "length_outlier" in reasons(api, long_one)
    listed = api.get("/episodes", params={"dataset": "s", "reason": "length_outlier"}).json()
    assert [e["id"] for e in listed["items"]] == [long_one]
    # More episodes arrive with a wide spread of lengths: the same episode is no longer unusual.
    for i, n in enumerate(range(20, 130, 5)):
        upload(api, smooth(n, seed=200 + i), dataset="s")
    live.drain()
    assert "length_outlier" not in reasons(api, long_one)
    assert (
        api.get("/episodes", params={"dataset": "s", "reason": "length_outlier"}).json()["items"]
        == []
    )


def test_policy_change_rescores_without_reupload(live: Live, api: httpx.Client) -> None:
    ids = [upload(api, smooth(40 + i, seed=i), dataset="p") for i in range(3)]
    live.drain()
    assert all(reasons(api, i) == {} for i in ids)
    r = api.put("/datasets/p/policy", json={"min_length": 42, "outlier_rule": "mad"})
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 2 and r.json()["rescore_jobs"] == 3
    assert api.get("/datasets/p/policy").json()["policy"]["min_length"] == 42
    live.drain()
    too_short = {i for i in ids if "too_short" in reasons(api, i)}
    assert too_short == set(ids[:2])
    assert reasons(api, ids[0])["too_short"]["scorer_version"] == "core 8.p2"
    bad = api.put("/datasets/p/policy", json={"min_length": 5, "max_length": 2})
    assert bad.status_code == 422
    assert api.post("/datasets/p/rescore").json() == {"dataset": "p", "jobs": 3}
    assert api.post("/datasets/nope/rescore").status_code == 404


def test_report_normalisation_and_compare(live: Live, api: httpx.Client) -> None:
    for i in range(6):
        upload(
            api,
            smooth(30 + 5 * i, seed=i),
            obs=smooth(30 + 5 * i, 4, seed=i),
            dataset="arm7",
            success="true" if i < 5 else "false",
        )
    upload(api, smooth(30, seed=9), dataset="arm7", success="")
    nan = smooth(30) * 100
    nan[3, 0] = np.nan
    upload(api, nan, dataset="arm7")
    for i in range(4):
        upload(api, smooth(30, dims=2, seed=50 + i) * 10, dataset="mobile")
    live.drain()
    datasets = {d["name"]: d for d in api.get("/datasets").json()}
    assert datasets["arm7"]["episodes"] == 8 and datasets["mobile"]["by_status"] == {"scored": 4}

    rep = api.get("/datasets/arm7/report").json()
    assert rep["episodes"] == 8 and rep["success"]["known"] == 7
    assert rep["success"]["rate"] == 6 / 7  # the unknown one is not counted as a success
    assert rep["checks"]["success_rate"]["status"] == "pass"
    assert rep["actions"]["dims"] == 3 and rep["actions"]["utilisation_basis"] == "course_formula"
    assert rep["diversity"]["sample_size"] == 6 and rep["flagged"] >= 1
    text = api.get("/datasets/arm7/report", params={"format": "text"}).text
    assert "DATASET QUALITY REPORT: arm7" in text and "Success rate: 85.7%" in text

    norm = api.get("/datasets/arm7/normalization").json()
    flagged = api.get("/episodes", params={"dataset": "arm7", "flagged": "true"}).json()["items"]
    assert len(flagged) == rep["flagged"]
    assert norm["dims"] == 3 and norm["episodes"] == 8 - rep["flagged"]  # flagged are excluded
    assert all(d["q01"] <= d["q99"] for d in norm["per_dim"])
    assert max(d["max"] for d in norm["per_dim"]) < 2  # the ×100 NaN episode is not in it

    cmp = api.get("/datasets/compare", params={"a": "arm7", "b": "mobile"}).json()
    assert cmp["dims"] == {"a": 3, "b": 2, "compared": 2}
    assert cmp["negative_transfer_risk"] is True and "dimensions" in cmp["warnings"][0]
    assert api.get("/datasets/ghost/report").status_code == 404


def test_failure_policy_jerk_threshold_and_tracking(live: Live, api: httpx.Client) -> None:
    failed = [upload(api, smooth(30, seed=i), dataset="f", success="false") for i in range(6)]
    ok = upload(api, smooth(30, seed=9), dataset="f", success="true")
    unknown = upload(api, smooth(30, seed=10), dataset="f", success="")
    assert api.put("/datasets/f/policy", json={"success_only": True}).status_code == 200
    live.drain()
    assert all("failed_episode" in reasons(api, e) for e in failed)
    assert reasons(api, ok) == {} and reasons(api, unknown) == {}  # unknown is not a failure
    api.put("/datasets/f/policy", json={"success_only": True, "keep_failed_fraction": 0.5})
    live.drain()
    kept = [e for e in failed if "failed_episode" not in reasons(api, e)]
    # A seeded share is kept for recovery learning: exactly those whose draw is under 0.5
    # (ids are random, so asserting "some but not all" of six would fail 3 % of runs).
    assert kept == [e for e in failed if kept_failure(e, 0.5)]
    api.put("/datasets/f/policy", json={"success_only": True, "keep_failed_fraction": 0.5})
    live.drain()
    assert kept == [e for e in failed if "failed_episode" not in reasons(api, e)]  # stable

    noisy = smooth(60) + np.random.default_rng(0).normal(0, 0.5, (60, 3))
    jerky = upload(api, noisy, dataset="j")
    calm = upload(api, smooth(60), dataset="j")
    api.put("/datasets/j/policy", json={"jerk_threshold": 0.5, "action_kind": "absolute"})
    upload(api, smooth(60, seed=3), obs=smooth(60, seed=3) + 0.1, dataset="j")
    live.drain()
    flag = reasons(api, jerky)["high_jerk"]
    assert flag["threshold"] == 0.5 and flag["value"] > 0.5
    assert "high_jerk" not in reasons(api, calm)
    tracked = api.get("/episodes", params={"dataset": "j"}).json()["items"][-1]
    assert abs(tracked["metrics"]["tracking_offset"]["value"] - 0.1) < 1e-6


def test_episode_detail_shows_per_dimension_actions_and_nan_steps(
    live: Live, api: httpx.Client
) -> None:
    a = smooth(40)
    a[[4, 7], 1] = np.nan
    eid = upload(api, a)
    live.drain()
    ep = api.get(f"/episodes/{eid}").json()
    dims = ep["actions"]
    assert len(dims) == 3 and dims[0]["min"] <= dims[0]["mean"] <= dims[0]["max"]
    assert ep["nonfinite_steps"] == {"action": [4, 7]}
    assert ep["keep_range"] == [
        ep["metrics"]["keep_start"]["value"],
        ep["metrics"]["keep_end"]["value"],
    ]

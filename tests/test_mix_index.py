"""The mixing index: kept up to date from the change sequence, it equals one loaded afresh."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from sqlalchemy import update

import service.mixing.reads as reads_module
from service.app import create_app
from service.datasets.statistics import Judged, flagged_by_reason
from service.datasets.statistics import _scored_ids as scored_ids
from service.datasets.statistics import judgements as read_judgements
from service.db import generation
from service.db.engine import reading, transaction
from service.db.models import Counter
from service.mixing import persist
from service.mixing.eligibility import Filters, judge_with, pools
from service.mixing.index import EligibilityIndex, Snapshot
from tests.conftest import Live, running
from tests.factory import populate_mix, smooth, upload


def _decoded(snap: Snapshot) -> dict[str, dict[str, list[Any]]]:
    """Every column with codes turned back into names (two indexes number them differently)."""
    out: dict[str, dict[str, list[Any]]] = {}
    for name, seg in snap.segments.items():
        c = seg.cols
        out[name] = {
            "id": c["id"].tolist(),
            "sha256": c["sha256"].tolist(),
            "task": [snap.tasks.names[i] for i in c["task"].tolist()],
            "embodiment": [snap.embodiments.names[i] for i in c["embodiment"].tolist()],
            "status": [snap.statuses.names[i] for i in c["status"].tolist()],
            "success": c["success"].tolist(),
            "created": c["created"].tolist(),
            "length": np.nan_to_num(c["length"], nan=-1.0).tolist(),
            "jerk": np.nan_to_num(c["jerk"], nan=-1.0).tolist(),
            "flags": [
                sorted(r for i, r in enumerate(snap.reasons.names) if f & (1 << i))
                for f in c["flags"].tolist()
            ],
            "verdict": c["verdict"].tolist(),
            "fail_u": np.nan_to_num(c["fail_u"], nan=-1.0).tolist(),
        }
    return out


def _pools(live: Live, snap: Snapshot, f: Filters) -> list[tuple[str, list[bytes], dict[str, int]]]:
    with reading(live.runtime.factory) as s:
        return [(p.dataset, p.ids.tolist(), p.excluded) for p in pools(s, snap, f)]


def test_incremental_index_equals_a_full_load(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    index: EligibilityIndex = live.app.state.mix_index
    # Fresh loads read in batches of 4 rows, so datasets straddle batch boundaries.
    monkeypatch.setattr(reads_module, "LOAD_BATCH", 4)

    def served() -> Snapshot:
        with reading(live.runtime.factory) as s:
            return index.snapshot(s)

    def fresh() -> Snapshot:
        with reading(live.runtime.factory) as s:
            return EligibilityIndex().snapshot(s)

    ids = populate_mix(live, api)
    served()
    loads = index.loads
    extra: list[str] = []

    def review(eid: str, verdict: str) -> Callable[[], object]:
        return lambda: api.post(
            f"/episodes/{eid}/review", json={"verdict": verdict}
        ).raise_for_status()

    def add(dataset: str, success: str = "true") -> Callable[[], None]:
        return lambda: extra.append(
            upload(api, smooth(40, seed=100 + len(extra)), dataset=dataset, success=success)
        )

    def edit(eid: str, **body: Any) -> Callable[[], object]:
        return lambda: api.patch(f"/episodes/{eid}", json=body).raise_for_status()

    def policy(dataset: str, **body: Any) -> Callable[[], object]:
        return lambda: api.put(f"/datasets/{dataset}/policy", json=body).raise_for_status()

    steps: list[Callable[[], Any]] = [
        review(ids["big"][0], "drop"),
        review(ids["bad"][0], "keep"),  # a verdict overrides the NaN flag
        add("mid"),  # queued: not scored yet
        live.drain,
        add("newcomer"),  # a dataset the index has not seen
        add("big", success="false"),
        add("big", success="false"),
        lambda: policy("big", success_only=True, keep_failed_fraction=0.5)(),
        live.drain,
        lambda: api.post("/datasets/big/worst", params={"fraction": 0.25}).raise_for_status(),
        lambda: api.post("/datasets/big/worst", params={"fraction": 0.1}).raise_for_status(),
        review(ids["big"][0], "keep"),  # the latest verdict wins
        policy("mid", outlier_rule="mad"),
        # Declared action bounds: a policy with lists in it still keys the pool cache.
        policy("tiny", action_low=[-5.0, -5.0, -5.0], action_high=[5.0, 5.0, 5.0]),
        # Edits: a move leaves one segment for another, a deletion leaves its segment.
        edit(ids["big"][1], dataset="mid"),
        edit(ids["mid"][0], task="stack", success=False),
        lambda: api.delete(f"/episodes/{ids['big'][2]}").raise_for_status(),
        live.drain,  # the rescores the edits queued
        edit(ids["big"][1], dataset="big"),  # and back
        lambda: api.post(
            "/episodes/bulk", json={"filter": {"dataset": ["tiny"]}, "set": {"dataset": "mid"}}
        ).raise_for_status(),  # "tiny" is left empty
        lambda: api.post(
            "/episodes/bulk-review", json={"filter": {"dataset": ["mid"]}, "verdict": "keep"}
        ).raise_for_status(),
        live.drain,
    ]
    filters = [
        Filters(),
        Filters(tolerate=frozenset({"nan_or_inf"})),
        Filters(tasks=("pick",), keep_failed_fraction=1.0),
        Filters(datasets=("big", "ghost"), exclude_only=frozenset({"worst_fraction"})),
    ]
    for step in steps:
        step()
        now, again = served(), fresh()
        assert _decoded(now) == _decoded(again)
        for f in filters:
            assert _pools(live, now, f) == _pools(live, again, f)
    assert index.loads == loads  # every change was read incrementally
    assert set(_decoded(served())) == {"big", "mid", "newcomer"}
    big = _pools(live, served(), Filters(datasets=("big",)))[0]
    assert ids["big"][0].encode() in big[1]  # kept by its latest verdict
    # Something is excluded (worst-fraction flags at least); under which reason it is counted
    # depends on which of its flags sorts first, and a worst episode may also be an outlier.
    assert sum(big[2].values()) >= 1


def test_many_changes_load_the_index_afresh(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    index: EligibilityIndex = live.app.state.mix_index
    monkeypatch.setattr(reads_module, "REFRESH_MIN", 3)  # the index is small: its 5 % is 0
    with reading(live.runtime.factory) as s:
        index.snapshot(s)
    loads = index.loads
    ids = populate_mix(live, api)  # 21 uploads and their scoring: more than 3 changes
    with reading(live.runtime.factory) as s:
        now = index.snapshot(s)
        again = EligibilityIndex().snapshot(s)
    assert index.loads == loads + 1 and _decoded(now) == _decoded(again)
    api.post(f"/episodes/{ids['big'][0]}/review", json={"verdict": "drop"}).raise_for_status()
    with reading(live.runtime.factory) as s:
        after = index.snapshot(s)
    assert index.loads == loads + 1  # one change: read incrementally again
    assert _decoded(after) == _decoded(fresh_snapshot(live))
    # The limit is a share of the index: 6 changes > REFRESH_MIN, but < half of 21 episodes.
    monkeypatch.setattr(reads_module, "REFRESH_SHARE", 0.5)
    for eid in ids["big"][1:7]:
        api.post(f"/episodes/{eid}/review", json={"verdict": "drop"}).raise_for_status()
    refreshed = index.refreshed_rows
    with reading(live.runtime.factory) as s:
        after = index.snapshot(s)
    assert index.loads == loads + 1 and index.refreshed_rows == refreshed + 6
    assert _decoded(after) == _decoded(fresh_snapshot(live))


def fresh_snapshot(live: Live) -> Snapshot:
    with reading(live.runtime.factory) as s:
        return EligibilityIndex().snapshot(s)


def test_the_index_is_loaded_when_the_server_starts(live: Live) -> None:
    index: EligibilityIndex = live.app.state.mix_index
    deadline = time.monotonic() + 30
    while index.loads == 0:  # the preload runs in a background thread
        assert time.monotonic() < deadline, "the mixing index was not preloaded"
        time.sleep(0.01)
    assert index.loads == 1


def test_a_mix_after_a_review_reflects_it(live: Live, api: httpx.Client) -> None:
    ids = populate_mix(live, api)
    params: dict[str, Any] = {"strategy": "uniform", "n": 60, "seed": 2, "datasets": "tiny"}
    before = api.get("/mix", params=params).json()
    assert before["datasets"]["tiny"]["eligible"] == 2
    assert api.get("/mix", params=params).content == api.get("/mix", params=params).content
    api.post(f"/episodes/{ids['tiny'][0]}/review", json={"verdict": "drop"}).raise_for_status()
    after = api.get("/mix", params=params).json()
    assert after["datasets"]["tiny"]["eligible"] == 1
    assert after["datasets"]["tiny"]["excluded"] == {"curator_drop": 1}
    assert {e["episode_id"] for e in after["entries"]} == {ids["tiny"][1]}


def test_metrics_show_the_index_and_the_cache(live: Live, api: httpx.Client) -> None:
    populate_mix(live, api)
    params = {"n": 20, "seed": 1}
    assert api.get("/mix", params=params).content == api.get("/mix", params=params).content
    text = api.get("/metrics").text
    assert "winnow_mix_index_episodes 21.0" in text  # 20 + the NaN episode
    assert "winnow_mix_index_loads_total 1.0" in text
    assert "winnow_mix_cache_hits_total 1.0" in text
    refreshed = [ln for ln in text.splitlines() if ln.startswith("winnow_mix_index_refreshed_rows")]
    assert refreshed and float(refreshed[0].split()[1]) > 0


def test_mix_filters_by_embodiment_task_and_time(live: Live, api: httpx.Client) -> None:
    early = [
        upload(api, smooth(30, seed=i), dataset="f", embodiment="franka", task="pick")
        for i in range(3)
    ]
    live.drain()
    cut = api.get(f"/episodes/{early[-1]}").json()["created_at"]
    late = [
        upload(api, smooth(30, seed=10 + i), dataset="f", embodiment="ur5", task="place")
        for i in range(2)
    ]
    live.drain()

    def chosen(**params: str) -> set[str]:
        m = api.get("/mix", params={"strategy": "uniform", "n": 40, **params}).json()
        return {e["episode_id"] for e in m["entries"]}

    assert chosen() == {*early, *late}
    assert chosen(embodiments="ur5") == set(late)
    assert chosen(tasks="pick,nothing") == set(early)
    assert chosen(created_after=cut) == set(late) | {early[-1]}  # inclusive
    assert chosen(created_before=cut) == set(early[:-1])  # exclusive
    assert chosen(embodiments="franka", created_after=cut) == {early[-1]}
    r = api.get("/mix", params={"n": 5, "embodiments": "spot"})
    assert r.status_code == 422 and "no eligible" in r.json()["error"]["message"]


def test_a_restart_reads_the_saved_index_and_the_changes_since(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    ids = populate_mix(live, api)
    first = EligibilityIndex(save_dir=tmp_path)
    with reading(live.runtime.factory) as s:
        first.snapshot(s)
    assert first.loads == 1 and first.save() == tmp_path / persist.FILENAME
    api.post(f"/episodes/{ids['big'][1]}/review", json={"verdict": "drop"}).raise_for_status()
    upload(api, smooth(30, seed=77), dataset="tiny")  # and one more episode, queued

    restarted = EligibilityIndex(save_dir=tmp_path)
    restarted.tasks.code("a task the first index never saw")  # codes differ from the file's
    restarted.reasons.code("a reason the first index never saw")
    with reading(live.runtime.factory) as s:
        snap = restarted.snapshot(s)
    assert restarted.restores == 1 and restarted.loads == 0 and restarted.refreshed_rows == 2
    assert _decoded(snap) == _decoded(fresh_snapshot(live))
    for f in (Filters(), Filters(tolerate=frozenset({"nan_or_inf"}))):
        assert _pools(live, snap, f) == _pools(live, fresh_snapshot(live), f)


def test_a_saved_index_that_does_not_fit_is_ignored(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    populate_mix(live, api)
    saver = EligibilityIndex(save_dir=tmp_path)
    with reading(live.runtime.factory) as s:
        saver.snapshot(s)
    path = saver.save()
    assert path is not None
    good = path.read_bytes()

    def restored() -> bool:
        # No background save: it would write a good file while the test spoils this one.
        index = EligibilityIndex(save_dir=tmp_path, autosave=False)
        with reading(live.runtime.factory) as s:
            snap = index.snapshot(s)
        assert _decoded(snap) == _decoded(fresh_snapshot(live))  # right either way
        return index.restores == 1

    assert restored()
    path.write_bytes(good[: len(good) // 2])  # cut short, as a crash mid-copy would
    assert not restored()
    path.write_bytes(b"not an npz at all")
    assert not restored()
    path.write_bytes(good)
    with transaction(live.runtime.factory) as s:  # another database (or a reset one)
        s.execute(
            update(Counter).where(Counter.name == generation.DATABASE_TOKEN).values(value=12345)
        )
    assert not restored()
    with transaction(live.runtime.factory) as s:  # and one whose history is behind the file
        s.execute(update(Counter).where(Counter.name == generation.ELIGIBILITY).values(value=1))
    assert not restored()


def test_the_server_saves_its_index_on_the_way_out_and_reads_it_back(
    live: Live, api: httpx.Client
) -> None:
    populate_mix(live, api)
    params: dict[str, Any] = {"strategy": "uniform", "n": 30, "seed": 4}
    expected = api.get("/mix", params=params).json()
    for _ in range(2):  # a second API process on the same data directory, started twice
        app = create_app(live.settings)
        with running(app) as url, httpx.Client(base_url=url, headers=api.headers) as other:
            assert other.get("/mix", params=params).json() == expected
            index: EligibilityIndex = app.state.mix_index
            assert index.restores == 1 and index.loads == 0
    assert (live.settings.data_dir / "mix-index" / persist.FILENAME).exists()


def test_a_save_that_fails_is_logged_not_raised(live: Live, tmp_path: Path) -> None:
    blocked = tmp_path / "not-a-directory"
    blocked.write_text("a file where the index directory should be")
    index = EligibilityIndex(save_dir=blocked, autosave=False)
    with reading(live.runtime.factory) as s:
        index.snapshot(s)
    assert index.save() is None and blocked.read_text().startswith("a file")


def _same_judgements(a: dict[str, Judged], b: dict[str, Judged]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        x, y = a[name], b[name]
        assert x.ids.tolist() == y.ids.tolist()
        assert x.scored.tolist() == y.scored.tolist() and x.member.tolist() == y.member.tolist()
        assert x.judgement.members == y.judgement.members
        for field in ("length_out", "jerk_out", "camera_out", "length_lo", "length_hi", "jerk_hi"):
            np.testing.assert_array_equal(getattr(x.judgement, field), getattr(y.judgement, field))


def test_judgements_from_the_index_equal_those_read_from_the_database(
    live: Live, api: httpx.Client
) -> None:
    rng = np.random.default_rng(3)
    for i, n in enumerate(rng.normal(200, 12, 30).round().astype(int)):
        upload(api, smooth(int(n), seed=i), dataset="len")
    for i in range(5):
        upload(api, smooth(3, seed=100 + i), dataset="len")  # too_short: not in the baseline
    long = upload(api, smooth(330, seed=7), dataset="len")
    jerky = smooth(200, seed=8) + rng.normal(0, 0.5, (200, 3))
    jerky_id = upload(api, jerky, dataset="len")
    for i in range(4):
        upload(api, smooth(40 + i, seed=200 + i), dataset="other")
    live.drain()
    index: EligibilityIndex = live.app.state.mix_index
    unloaded = EligibilityIndex()
    with reading(live.runtime.factory) as s:
        from_db = read_judgements(s, None)
        assert unloaded.loaded(s) is None  # a fresh index is not waited for: the database
        _same_judgements(from_db, judge_with(unloaded)(s, None))
        from_index = judge_with(index)(s, None)
        _same_judgements(from_db, from_index)
        assert unloaded.loads == 0
        # The unflagged episodes (normalisation's population): the index's flags, or SQL.
        for name in from_db:
            assert from_db[name].unflagged_ids() is None
            by_sql = scored_ids(s, name, True, read_judgements)
            assert from_index[name].unflagged_ids() == by_sql
            assert scored_ids(s, name, True, judge_with(index)) == by_sql
    assert set(from_db["len"].outliers("length_outlier")) == {long}
    assert jerky_id in from_db["len"].outliers("jerk_outlier")
    # A change after the index loaded: refreshed from the change sequence, still the same.
    api.post(f"/episodes/{long}/review", json={"verdict": "keep"}).raise_for_status()
    later = upload(api, smooth(340, seed=9), dataset="len")
    live.drain()
    with reading(live.runtime.factory) as s:
        _same_judgements(read_judgements(s, ["len"]), judge_with(index)(s, ["len"]))
    page = api.get("/episodes", params={"dataset": "len", "reason": "length_outlier"}).json()
    assert {e["id"] for e in page["items"]} == {long, later}
    report = api.get("/datasets/len/report").json()
    assert report["relative"]["length_outliers"] == 2
    summary = api.get("/flags/summary").json()
    with reading(live.runtime.factory) as s:
        for name in ("len", "other"):
            by_reason = flagged_by_reason(s, name)
            assert summary[name] == {r: len(ids) for r, ids in sorted(by_reason.items())}
    assert summary["len"]["length_outlier"] == 2 and summary["len"]["too_short"] == 5

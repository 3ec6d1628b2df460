"""Editing and deleting episodes after upload: the audit trail, what follows an edit (rescore,
mixes, statistics), bulk operations, re-uploads that disagree, and stored manifests."""

from __future__ import annotations

import hashlib
import io

import httpx
import numpy as np
import pytest

import service.episodes.editing as editing_module
from service.db.engine import reading
from service.events import repository as events
from service.mcapio.write import write_episode
from tests.conftest import Live
from tests.factory import OCTET, reasons, smooth, stored_blobs, upload

SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


def _bytes(seed: int = 0, **meta: str) -> bytes:
    buf = io.BytesIO()
    labels = {"dataset": "a", "task": "pick", "success": "true", **meta}
    write_episode(buf, actions=smooth(30, seed=seed), metadata=labels)
    return buf.getvalue()


def _event_kinds(live: Live) -> set[str]:
    with reading(live.runtime.factory) as s:
        return {e.kind for e in events.after(s, 0, limit=10_000)}


def _mixed(api: httpx.Client, **params: str | int) -> dict[str, set[str]]:
    m = api.get("/mix", params={"n": 200, "strategy": "uniform", **params}).json()
    out: dict[str, set[str]] = {}
    for e in m["entries"]:
        out.setdefault(e["dataset"], set()).add(e["episode_id"])
    return out


def test_a_move_is_recorded_rescored_under_the_new_policy_and_mixed_there(
    live: Live, api: httpx.Client
) -> None:
    eid = upload(api, smooth(30), dataset="a")
    keep = upload(api, smooth(30, seed=1), dataset="a")
    live.drain()
    assert eid in _mixed(api)["a"]
    api.put("/datasets/b/policy", json={"min_length": 50}).raise_for_status()
    curator = live.client(live.key("curator"))
    r = curator.patch(
        f"/episodes/{eid}",
        json={"dataset": "b", "task": "place", "note": "uploaded to the wrong dataset"},
    )
    assert r.status_code == 200, r.text
    assert (r.json()["dataset"], r.json()["task"]) == ("b", "place")
    mixed = _mixed(api)
    assert eid not in mixed["a"] and keep in mixed["a"]
    edits = api.get(f"/episodes/{eid}/edits").json()
    assert [(e["field"], e["previous"], e["value"]) for e in edits] == [
        ("dataset", "a", "b"),
        ("task", "pick up the cup", "place"),
    ]
    assert {e["note"] for e in edits} == {"uploaded to the wrong dataset"}
    assert {e["editor_name"] for e in edits} == {"test curator"}
    assert edits[0]["id"] < edits[1]["id"] and edits[0]["created_at"]
    # The move queued a rescore: the new dataset's policy judges it, its statistics count it.
    assert live.drain() == 1
    assert "too_short" in reasons(api, eid)
    assert eid not in _mixed(api).get("b", set())
    assert api.get("/datasets/a/report").json()["episodes"] == 1
    assert api.get("/datasets/b/report").json()["episodes"] == 1
    # Edited labels survive the rescore's re-derivation from the file.
    episode = api.get(f"/episodes/{eid}").json()
    assert episode["task"] == "place" and episode["extra"]["label_sources"]["task"] == "edit"
    assert "edited" in _event_kinds(live)


def test_edit_validation_roles_and_no_op_edits(live: Live, api: httpx.Client) -> None:
    eid = upload(api, smooth(30))
    for body, status in [
        ({"dataset": None}, 422),  # only success and operator can be null
        ({"datasett": "x"}, 422),  # unknown keys are named, not ignored
        ({"dataset": ""}, 422),
        ({"success": "maybe"}, 422),
        ({"task": "pick\u0000up"}, 422),  # PostgreSQL refuses NUL in text: a 422, not a 500
        ({"operator": None, "success": None}, 200),
    ]:
        r = api.patch(f"/episodes/{eid}", json=body)
        assert r.status_code == status, (body, r.text)
    assert "datasett" in api.patch(f"/episodes/{eid}", json={"datasett": "x"}).text
    assert api.get(f"/episodes/{eid}").json()["success"] is None
    n = len(api.get(f"/episodes/{eid}/edits").json())
    assert api.patch(f"/episodes/{eid}", json={"success": None}).status_code == 200
    assert len(api.get(f"/episodes/{eid}/edits").json()) == n  # nothing changed, nothing kept
    assert api.patch("/episodes/nope", json={"task": "x"}).status_code == 404
    assert api.get("/episodes/nope/edits").status_code == 404
    for role in ("trainer", "robot"):
        r = live.client(live.key(role)).patch(f"/episodes/{eid}", json={"task": "x"})
        assert r.status_code == 403
    assert live.client(live.key("curator")).delete(f"/episodes/{eid}").status_code == 403


def test_delete_removes_rows_and_blob_keeps_the_record_and_stored_manifests(
    live: Live, api: httpx.Client
) -> None:
    data = _bytes()
    r = api.post("/episodes", content=data, headers=OCTET)
    eid = r.json()["id"]
    other = upload(api, smooth(30, seed=3), dataset="a")
    live.drain()
    api.post(f"/episodes/{eid}/review", json={"verdict": "keep"}).raise_for_status()
    stored = api.post("/mixes", params={"n": 20, "strategy": "uniform"})
    mix_id, before = stored.json()["id"], stored.content
    assert api.get(f"/mixes/{mix_id}").headers["Winnow-Deleted-Episodes"] == "0"
    blobs = stored_blobs(live)
    gone = api.delete(f"/episodes/{eid}", params={"note": "operator's test run"})
    assert gone.status_code == 200, gone.text
    body = gone.json()
    assert body["deleted"] and body["blob_removed"]
    assert body["edit"]["field"] == "deleted" and body["edit"]["note"] == "operator's test run"
    assert body["edit"]["previous"]["sha256"] == hashlib.sha256(data).hexdigest()
    assert body["edit"]["previous"]["verdict"] == "keep"
    assert api.get(f"/episodes/{eid}").status_code == 404
    assert api.delete(f"/episodes/{eid}").status_code == 404
    assert len(stored_blobs(live)) == len(blobs) - 1
    # The record outlives the episode.
    assert [e["field"] for e in api.get(f"/episodes/{eid}/edits").json()] == ["deleted"]
    # Mixes stop drawing it; the stored manifest is the same bytes and says what is gone.
    assert _mixed(api)["a"] == {other}
    again = api.get(f"/mixes/{mix_id}")
    assert again.content == before and again.headers["Winnow-Deleted-Episodes"] == "1"
    assert again.headers["Link"] == f'</mixes/{mix_id}/changes>; rel="changes"'
    changes = api.get(f"/mixes/{mix_id}/changes").json()
    assert changes["deleted"] == [eid] and changes["revision_now"] > changes["stored_at_revision"]
    # The same bytes can come back: a new episode with its blob stored again.
    back = api.post("/episodes", content=data, headers=OCTET)
    assert back.status_code == 202 and back.json()["id"] != eid
    assert api.get(f"/episodes/{back.json()['id']}/mcap").content == data
    assert "deleted" in _event_kinds(live)


def test_stored_manifests_record_the_label_revision_and_what_changed_since(
    live: Live, api: httpx.Client
) -> None:
    ids = [upload(api, smooth(30, seed=i), dataset="a", task="pick") for i in range(3)]
    live.drain()
    params: dict[str, str | int] = {"n": 30, "strategy": "uniform"}
    first = api.post("/mixes", params=params)
    head = first.json()
    assert head["label_revision"] == 0
    api.patch(f"/episodes/{ids[0]}", json={"task": "stack", "note": "mislabelled"})
    again = api.get(f"/mixes/{head['id']}")
    assert again.content == first.content  # stored bytes never change
    changes = api.get(f"/mixes/{head['id']}/changes").json()
    assert changes["deleted"] == [] and changes["edited_total"] == 1
    (edited,) = changes["edited"]
    assert edited["episode_id"] == ids[0] and edited["labels_then"]["task"] == "pick"
    assert [(c["field"], c["previous"], c["value"]) for c in edited["changes"]] == [
        ("task", "pick", "stack")
    ]
    # The same parameters now see other labels: another manifest, which says which revision.
    second = api.post("/mixes", params=params).json()
    assert second["id"] != head["id"] and second["label_revision"] > 0
    tasks = {e["episode_id"]: e["task"] for e in second["entries"]}
    assert tasks[ids[0]] == "stack"
    assert api.get(f"/mixes/{second['id']}/changes").json()["edited"] == []
    assert api.get("/mixes/nope/changes").status_code == 404


def test_bulk_edit_and_bulk_review_by_filter(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    good = [upload(api, smooth(30, seed=i), dataset="bulk", robot_id="r1") for i in range(3)]
    bad = smooth(30)
    bad[3, 0] = np.nan
    nan_id = upload(api, bad, dataset="bulk", robot_id="r1")
    live.drain()
    where = {"dataset": ["bulk"], "reason": ["nan_or_inf"]}
    body = {"filter": where, "set": {"embodiment": "ur5"}, "note": "fleet audit"}
    dry = api.post("/episodes/bulk", json={**body, "dry_run": True}).json()
    assert dry == {"matched": 1, "changed": 0, "episode_ids": [nan_id], "dry_run": True}
    assert api.get(f"/episodes/{nan_id}").json()["embodiment"] == ""
    done = api.post("/episodes/bulk", json=body).json()
    assert done["changed"] == 1 and api.get(f"/episodes/{nan_id}").json()["embodiment"] == "ur5"
    everyone = {"filter": {"robot_id": ["r1"]}, "set": {"operator": "ana"}}
    assert api.post("/episodes/bulk", json=everyone).json()["changed"] == 4
    assert api.post("/episodes/bulk", json=everyone).json()["changed"] == 0  # already so
    for bad_body in (
        {"filter": {}, "set": {"task": "x"}},  # no criterion: not "every episode"
        {"filter": {"dataset": ["bulk"]}, "set": {}},
        {"filter": {"reason": ["no_such_reason"]}, "set": {"task": "x"}},
        {"filter": {"datasets": ["bulk"]}, "set": {"task": "x"}},
    ):
        r = api.post("/episodes/bulk", json=bad_body)
        assert r.status_code == 422, (bad_body, r.text)
    review = {"filter": {"ids": good[:2]}, "verdict": "drop", "note": "blurry"}
    assert api.post("/episodes/bulk-review", json=review).json()["changed"] == 2
    assert api.post("/episodes/bulk-review", json=review).json()["changed"] == 0
    history = api.get(f"/episodes/{good[0]}/reviews").json()
    assert [(h["verdict"], h["note"], h["reviewer_name"]) for h in history] == [
        ("drop", "blurry", "bootstrap")
    ]
    assert good[0] not in _mixed(api).get("bulk", set())
    monkeypatch.setattr(editing_module, "BULK_MAX", 2)
    r = api.post("/episodes/bulk", json={"filter": {"dataset": ["bulk"]}, "set": {"task": "x"}})
    assert r.status_code == 422 and "more than 2" in r.text
    trainer = live.client(live.key("trainer"))
    assert trainer.post("/episodes/bulk-review", json=review).status_code == 403


def test_a_reupload_that_disagrees_with_the_stored_labels_says_how(
    live: Live, api: httpx.Client
) -> None:
    data = _bytes()
    first = api.post("/episodes", content=data, headers=OCTET).json()
    same = api.post("/episodes", content=data, headers=OCTET)
    assert same.status_code == 200 and same.json()["differences"] == []
    other = api.post("/episodes", content=data, headers=OCTET, params={"task": "place"})
    body = other.json()
    assert other.status_code == 200 and body["duplicate"] and body["task"] == "pick"
    assert body["differences"] == [{"field": "task", "stored": "pick", "uploaded": "place"}]
    assert "PATCH /episodes/" in body["warnings"][0]
    # After a curator's edit, a plain retry of the file says the stored value was edited.
    api.patch(f"/episodes/{first['id']}", json={"success": False})
    retry = api.post("/episodes", content=data, headers=OCTET).json()
    assert retry["differences"] == [{"field": "success", "stored": False, "uploaded": True}]
    assert "edited after upload" in retry["warnings"][0]
    # The fast path (a retry that names its hash and key) compares what the request gives.
    headers = {**OCTET, "Idempotency-Key": "k1", "X-Content-SHA256": first["sha256"]}
    api.post("/episodes", content=data, headers=headers)
    fast = api.post("/episodes", content=data, headers=headers, params={"dataset": "z"}).json()
    assert fast["differences"] == [{"field": "dataset", "stored": "a", "uploaded": "z"}]


@SQLITE
def test_client_edits_deletes_and_reads_the_trail(live: Live, api: httpx.Client) -> None:
    from winnow_client import WinnowClient

    eid = upload(api, smooth(30))
    with WinnowClient(live.url, live.key("admin")) as c:
        assert c.edit(eid, task="wipe", note="typo")["task"] == "wipe"
        assert [e["field"] for e in c.edits(eid)] == ["task"]
        result = c.bulk_edit({"ids": [eid]}, {"robot_id": "r9"}, dry_run=True)
        assert result["episode_ids"] == [eid] and result["changed"] == 0
        assert c.bulk_review({"ids": [eid]}, "keep")["changed"] == 1
        assert c.delete(eid, note="dup")["blob_removed"]
        assert [e["field"] for e in c.edits(eid)] == ["task", "deleted"]


def test_an_upload_keeps_its_blob_when_a_deletion_of_the_same_bytes_races_it(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Upload A has published its blob but not committed its row. Meanwhile an upload B of the
    same bytes commits, and B's episode is deleted: no committed row names the bytes then, so
    the deletion removes the blob. A must still end with its blob (service/db/locks.py): it
    finds the blob gone in its own transaction and publishes its staged copy again."""
    data = _bytes(seed=11)
    sha = hashlib.sha256(data).hexdigest()
    store = live.runtime.blobs
    stage = store.stage
    raced: list[dict[str, object]] = []

    def racing_stage() -> object:
        staged = stage()
        publish = staged.publish

        def publish_then_race(digest: str) -> None:
            publish(digest)
            if digest == sha and not raced:
                raced.append({})
                with live.client() as other:
                    b = other.post("/episodes", content=data, headers=OCTET)
                    assert b.status_code == 202, b.text  # created, not a duplicate (200)
                    gone = other.delete(f"/episodes/{b.json()['id']}", params={"note": "race"})
                    assert gone.status_code == 200, gone.text
                    raced[0] = gone.json()
                assert not store.exists(sha)  # the deletion took the blob A published

        staged.publish = publish_then_race  # type: ignore[method-assign,assignment]
        return staged

    monkeypatch.setattr(store, "stage", racing_stage)
    a = api.post("/episodes", content=data, headers=OCTET)
    assert a.status_code == 202, a.text
    assert raced and raced[0]["blob_removed"] is True
    assert store.exists(sha)
    with store.local_file(sha) as path:
        assert path.read_bytes() == data
    monkeypatch.undo()
    live.drain()
    assert api.get(f"/episodes/{a.json()['id']}").json()["status"] == "scored"
    assert len(stored_blobs(live)) == 1  # its blob, and no staged copy left behind

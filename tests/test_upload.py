"""Upload against the real app under uvicorn with a temporary SQLite file."""

from __future__ import annotations

import hashlib

import httpx
import pytest

from service.db.engine import transaction
from service.db.models import Episode, Job
from service.errors import Unprocessable
from service.ingest.metadata import parse_success
from tests.conftest import Live
from tests.factory import episode_bytes, stored_blobs

OCTET = {"Content-Type": "application/octet-stream"}


def _counts(live: Live) -> tuple[int, int]:
    with transaction(live.runtime.factory) as s:
        return s.query(Episode).count(), s.query(Job).count()


def test_upload_is_accepted_claimed_and_scored(live: Live, api: httpx.Client) -> None:
    data = episode_bytes(
        50,
        metadata={
            "dataset": "pick",
            "task": "pick up the cup",
            "embodiment": "franka",
            "success": "true",
            "robot_id": "arm-1",
            "site": "lab-2",
        },
        encoding="ros2",
    )
    r = api.post("/episodes", content=data, headers=OCTET)
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] == "queued" and body["duplicate"] is False
    assert body["sha256"] == hashlib.sha256(data).hexdigest()
    assert body["links"] == {
        "self": f"/episodes/{body['id']}",
        "mcap": f"/episodes/{body['id']}/mcap",
    }
    assert r.headers["location"] == f"/episodes/{body['id']}"
    assert body["success"] is True and body["embodiment"] == "franka"
    assert body["extra"]["site"] == "lab-2" and body["extra"]["mcap_profile"] == "ros2"

    assert live.drain() == 1
    ep = api.get(f"/episodes/{body['id']}").json()
    assert ep["status"] == "scored"
    assert ep["metrics"]["length"]["value"] == 50
    assert abs(ep["metrics"]["duration_s"]["value"] - 4.9) < 1e-9
    assert ep["metrics"]["length"]["scorer_version"] == "8.p1"  # core scorer 8, policy 1
    with transaction(live.runtime.factory) as s:
        job = s.query(Job).one()
        assert (job.state, job.attempts, job.worker is not None) == ("done", 1, True)


def test_duplicate_upload_returns_the_same_episode(live: Live, api: httpx.Client) -> None:
    data = episode_bytes(10)
    first = api.post("/episodes", content=data, headers=OCTET)
    again = api.post("/episodes", content=data, headers=OCTET, params={"task": "other"})
    assert (first.status_code, again.status_code) == (202, 200)
    assert again.json()["id"] == first.json()["id"] and again.json()["duplicate"] is True
    assert _counts(live) == (1, 1)


def test_idempotency_key(live: Live, api: httpx.Client) -> None:
    a, b = episode_bytes(10, seed=1), episode_bytes(10, seed=2)
    key = {"Idempotency-Key": "robot-7-episode-0042", **OCTET}
    first = api.post("/episodes", content=a, headers=key)
    retry = api.post("/episodes", content=a, headers=key)
    assert (first.status_code, retry.status_code) == (202, 200)
    assert retry.json()["id"] == first.json()["id"]
    sha_b = hashlib.sha256(b).hexdigest()
    for headers in (key, {**key, "X-Content-SHA256": sha_b}):
        reused = api.post("/episodes", content=b, headers=headers)
        assert reused.status_code == 409
        assert reused.json()["error"]["code"] == "idempotency_key_reused"
    assert _counts(live) == (1, 1)
    # Keys are scoped per API key: another robot may use the same string.
    other = live.client(live.key("robot"))
    assert other.post("/episodes", content=b, headers=key).status_code == 202


def test_checksum_mismatch_stores_nothing(live: Live, api: httpx.Client) -> None:
    data = episode_bytes(10)
    r = api.post("/episodes", content=data, headers={"X-Content-SHA256": "0" * 64, **OCTET})
    assert r.status_code == 400
    err = r.json()["error"]
    assert err["code"] == "checksum_mismatch"
    assert err["detail"]["actual"] == hashlib.sha256(data).hexdigest()
    assert _counts(live) == (0, 0) and stored_blobs(live) == []
    good = api.post(
        "/episodes",
        content=data,
        headers={"X-Content-SHA256": hashlib.sha256(data).hexdigest().upper(), **OCTET},
    )
    assert good.status_code == 202
    bad = api.post("/episodes", content=data, headers={"X-Content-SHA256": "xyz", **OCTET})
    assert bad.status_code == 400 and "64 hex" in bad.json()["error"]["message"]


def test_non_mcap_is_refused_and_leaves_nothing(live: Live, api: httpx.Client) -> None:
    cases = {
        b"\x89PNG\r\n\x1a\n" + bytes(100): "magic",
        episode_bytes(30)[:-100]: "truncated",
        episode_bytes(30) + b"junk": "after the closing magic",
        b"": "empty",
    }
    for body, words in cases.items():
        r = api.post("/episodes", content=body, headers=OCTET)
        assert r.status_code == 400, r.text
        assert r.json()["error"]["code"] == "invalid_mcap" and words in r.json()["error"]["message"]
    assert _counts(live) == (0, 0) and stored_blobs(live) == []


def test_form_uploads_get_a_pointer_to_the_raw_body(api: httpx.Client) -> None:
    r = api.post("/episodes", files={"file": ("e.mcap", episode_bytes(5))})
    assert r.status_code == 415 and "raw body" in r.json()["error"]["message"]


def test_oversize_is_refused_before_and_while_reading(live: Live, api: httpx.Client) -> None:
    data = episode_bytes(200)
    limited = live.settings.model_copy(update={"max_upload_bytes": len(data) - 1})
    live.runtime.settings = limited
    r = api.post("/episodes", content=data, headers=OCTET)
    assert r.status_code == 413 and r.json()["error"]["code"] == "payload_too_large"
    assert str(len(data)) in r.json()["error"]["message"]  # refused on Content-Length alone

    def chunks() -> object:  # no Content-Length: refused once the stream passes the limit
        for i in range(0, len(data), 1000):
            yield data[i : i + 1000]

    r = api.post("/episodes", content=chunks(), headers=OCTET)  # type: ignore[arg-type]
    assert r.status_code == 413
    assert _counts(live) == (0, 0) and stored_blobs(live) == []


def test_metadata_rules(live: Live, api: httpx.Client) -> None:
    no_dataset = episode_bytes(5, metadata={"task": "wave"})
    r = api.post("/episodes", content=no_dataset, headers=OCTET)
    assert r.status_code == 422 and "dataset is required" in r.json()["error"]["message"]
    r = api.post(
        "/episodes",
        content=no_dataset,
        headers=OCTET,
        params={"dataset": "waves", "success": "false", "robot_id": "r9"},
    )
    assert r.status_code == 202
    assert (r.json()["dataset"], r.json()["success"], r.json()["robot_id"]) == (
        "waves",
        False,
        "r9",
    )
    r = api.post("/episodes", content=episode_bytes(6), headers=OCTET, params={"success": "maybe"})
    assert r.status_code == 422 and "success" in r.json()["error"]["message"]
    unknown = api.post("/episodes", content=episode_bytes(7), headers=OCTET).json()
    assert unknown["success"] is None  # missing success is unknown, never assumed true


@pytest.mark.parametrize(
    ("given", "read"),
    [
        *[("true", True), (" Succeeded ", True), ("SUCCESS", True), ("passed", True)],
        *[("ok", True), ("0", False), ("Failure", False), ("failed", False)],
        *[("", None), (None, None)],
    ],
)
def test_success_in_the_words_recorders_write(given: str | None, read: bool | None) -> None:
    assert parse_success(given) is read


def test_a_success_that_is_neither_is_refused() -> None:
    with pytest.raises(Unprocessable, match="success must be true or false, got 'partial'"):
        parse_success("partial")

"""Near-duplicates are found whatever order the twins are scored in: together in one worker
batch (an archive's files), or the later upload first. The later of a pair (by id, upload
order) is the one flagged, naming the earlier."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
from sqlalchemy import select, text
from sqlalchemy.exc import OperationalError

from service.db import locks
from service.db.engine import reading, transaction
from service.db.models import Event
from service.mcapio.write import write_episode
from tests.conftest import Live
from tests.factory import OCTET, reasons
from tests.test_batch_upload import tar_of

TAR = {"Content-Type": "application/x-tar"}


def _demo(seed: int) -> np.ndarray:
    return np.cumsum(np.random.default_rng(seed).normal(size=(200, 4)), axis=0)


def _replay(actions: np.ndarray, seed: int) -> np.ndarray:
    """The same motion recorded again: sensor noise far below the signature's resolution."""
    return actions + np.random.default_rng(1000 + seed).normal(0, 1e-6, actions.shape)


def _file(actions: np.ndarray, dataset: str = "tw", **meta: str) -> bytes:
    buf = io.BytesIO()
    labels = {"dataset": dataset, "task": "pick", "success": "true", **meta}
    write_episode(buf, actions=actions, metadata=labels)
    return buf.getvalue()


def test_twins_in_one_archive_are_all_found(live: Live, api: httpx.Client) -> None:
    members = []
    for k in range(8):
        members.append((f"pair{k}-a.mcap", _file(_demo(k), take="a")))
        members.append((f"pair{k}-b.mcap", _file(_replay(_demo(k), k), take="b")))
    r = api.post("/episodes/batch", content=tar_of(members), headers=TAR)
    assert r.status_code == 200, r.text
    ids = [item["id"] for item in r.json()["items"]]
    # One archive's files get ids within a millisecond or two, their order partly random,
    # and a worker scores them a batch at a time.
    live.drain()
    for k in range(8):
        earlier, later = sorted(ids[2 * k : 2 * k + 2])
        assert "near_duplicate" not in reasons(api, earlier)
        flag = reasons(api, later)["near_duplicate"]
        assert flag["detail"].startswith(f"twin {earlier}:"), flag
    # No pair across demonstrations.
    assert sum("near_duplicate" in reasons(api, i) for i in ids) == 8


def test_a_later_twin_scored_first_is_flagged_when_its_earlier_twin_is_scored(
    live: Live, api: httpx.Client
) -> None:
    # The earlier upload first lands where it cannot be scored (its dataset maps a topic
    # the file lacks), so its later twin is scored first and finds nothing.
    cfg = {"action_topic": "/not/recorded"}
    assert api.put("/datasets/staging/config", json=cfg).status_code == 200
    r = api.post("/episodes", content=_file(_demo(1), dataset="staging"), headers=OCTET)
    earlier = r.json()["id"]
    live.drain()
    r = api.post("/episodes", content=_file(_replay(_demo(1), 1)), headers=OCTET)
    later = r.json()["id"]
    live.drain()
    assert earlier < later and "near_duplicate" not in reasons(api, later)
    mix = api.get("/mix", params={"n": 10}).json()
    assert mix["datasets"]["tw"]["eligible"] == 1
    # Moved where it can be scored, the earlier one is scored again and finds its later twin.
    edit = {"dataset": "tw", "note": "uploaded to the wrong dataset"}
    assert api.patch(f"/episodes/{earlier}", json=edit).status_code == 200
    live.drain()
    assert "near_duplicate" not in reasons(api, earlier)
    flag = reasons(api, later)["near_duplicate"]
    assert flag["detail"].startswith(f"twin {earlier}:"), flag
    # The mixing index sees the new flag; the events say so.
    mix = api.get("/mix", params={"n": 10}).json()
    assert mix["datasets"]["tw"]["eligible"] == 1
    assert mix["datasets"]["tw"]["excluded"].get("near_duplicate") == 1
    assert {e["episode_id"] for e in mix["entries"]} == {earlier}
    with reading(live.runtime.factory) as s:
        told = s.scalars(
            select(Event.data).where(Event.kind == "flagged", Event.episode_id == later)
        )
        assert {"reasons": ["near_duplicate"]} in list(told)
    # A rescore of both finds the same pair, once.
    assert api.post("/datasets/tw/rescore").status_code == 202
    live.drain()
    assert "near_duplicate" not in reasons(api, earlier)
    assert reasons(api, later)["near_duplicate"]["detail"].startswith(f"twin {earlier}:")


@pytest.mark.parametrize("settings", ["postgresql+s3"], indirect=True)
def test_twins_scored_at_once_take_turns_on_their_shared_band(live: Live) -> None:
    # Two workers storing twins at the same moment: each would miss the other's uncommitted
    # signature, so the second waits on the band they share (service/db/locks.py).
    factory = live.runtime.factory
    with transaction(factory) as first:
        locks.signature_bands(first, [(2, 41), (0, 7)])
        with pytest.raises(OperationalError, match="lock timeout"), transaction(factory) as second:
            second.execute(text("SET LOCAL lock_timeout = '200ms'"))
            locks.signature_bands(second, [(1, 9), (2, 41)])
        with transaction(factory) as other_bands:
            other_bands.execute(text("SET LOCAL lock_timeout = '200ms'"))
            locks.signature_bands(other_bands, [(1, 9), (3, 41)])


def _reach(target: np.ndarray, seed: int) -> np.ndarray:
    """A scripted reach: one smooth velocity profile from the same start to `target`, with
    a real encoder's noise (1e-4)."""
    s = (1 - np.cos(np.linspace(0, np.pi, 200))) / 2
    start = np.array([0.4, 0.0, 0.3])
    noise = np.random.default_rng(seed).normal(0, 1e-4, (200, 3))
    reach: np.ndarray = start + (target - start) * s[:, None] + noise
    return reach


def test_scripted_reaches_to_different_targets_are_not_twins(live: Live, api: httpx.Client) -> None:
    """A scripted collection (one motion, randomised targets): standardised, every reach that
    goes the same way hashes alike — 0 or 1 of 64 bits apart — so they were all flagged
    near_duplicate and left out of mixes. Their levels differ; a replay's do not."""
    rng = np.random.default_rng(3)
    targets = [np.array([0.4, 0.0, 0.3]) + rng.uniform([0.05, 0.05, -0.25], [0.25, 0.2, -0.1])]
    for _ in range(7):
        targets.append(targets[-1] + rng.uniform([0.03, 0.03, 0.02], [0.06, 0.06, 0.04]))
    reaches = [_reach(t, seed=i) for i, t in enumerate(targets)]
    ids = [api.post("/episodes", content=_file(r), headers=OCTET).json()["id"] for r in reaches]
    replay = api.post(
        "/episodes", content=_file(_reach(targets[2], seed=99)), headers=OCTET
    ).json()["id"]
    live.drain()
    assert all("near_duplicate" not in reasons(api, e) for e in ids)
    flag = reasons(api, replay)["near_duplicate"]
    assert f"twin {ids[2]}" in str(flag["detail"])
    assert flag["scorer_version"].startswith("signature 2")

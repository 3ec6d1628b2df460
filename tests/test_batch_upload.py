"""POST /episodes/batch: a tar archive of MCAP files, each judged alone, stored in groups."""

from __future__ import annotations

import io
import shutil
import subprocess
import tarfile
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from service.db.engine import transaction
from service.db.models import Episode, Event, Job
from service.ingest import batch
from tests import hostile
from tests.conftest import Live
from tests.factory import episode_bytes, stored_blobs
from tests.realistic import ros2_episode, teleop_episode

TAR = {"Content-Type": "application/x-tar"}
OCTET = {"Content-Type": "application/octet-stream"}


def tar_of(members: list[tuple[str, bytes]], fmt: int = tarfile.PAX_FORMAT) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=fmt) as t:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def _rows(live: Live) -> tuple[int, int, int]:
    with transaction(live.runtime.factory) as s:
        return (
            s.query(Episode).count(),
            s.query(Job).count(),
            s.query(Event).filter(Event.kind == "uploaded").count(),
        )


def _staged(live: Live) -> list[str]:
    return [b for b in stored_blobs(live) if "staging" in b or b.startswith("multipart:")]


def _by_name(body: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {item["name"]: item for item in body["items"]}


def test_each_file_is_judged_alone_and_the_good_ones_are_stored_and_scored(
    live: Live, api: httpx.Client
) -> None:
    known = episode_bytes(30, seed=9, metadata={"dataset": "pick", "task": "pick"})
    first = api.post("/episodes", content=known, headers=OCTET).json()
    ros2 = ros2_episode(
        [
            (
                "/action",
                "std_msgs/msg/Float64MultiArray",
                np.random.default_rng(1).normal(size=(60, 7)),
            )
        ],
        metadata={"dataset": "pick", "task": "stack the cups"},
    )
    good = episode_bytes(40, seed=1, encoding="json", metadata={"dataset": "pick", "task": "x"})
    archive = tar_of(
        [
            ("run1/ep1.mcap", good),
            ("run1/ros2.mcap", ros2),
            ("run1/bad_crc.mcap", hostile.bad_crc()),
            ("run1/notes.txt", b"operator notes, not an episode\n"),
            ("run1/again.mcap", good),  # the same bytes twice in one archive
            ("run1/known.mcap", known),  # stored before, by a single upload
            ("run1/empty.mcap", b""),
        ]
    )
    r = api.post("/episodes/batch", content=archive, headers=TAR, params={"task": "pick"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["stored"], body["duplicates"], body["refused"]) == (2, 2, 3)
    items = _by_name(body)
    assert [i["name"] for i in body["items"]] == [
        "run1/ep1.mcap",
        "run1/ros2.mcap",
        "run1/bad_crc.mcap",
        "run1/notes.txt",
        "run1/again.mcap",
        "run1/known.mcap",
        "run1/empty.mcap",
    ]
    assert items["run1/ep1.mcap"]["status"] == 202 and not items["run1/ep1.mcap"]["duplicate"]
    assert items["run1/again.mcap"]["status"] == 200
    assert items["run1/again.mcap"]["id"] == items["run1/ep1.mcap"]["id"]
    assert items["run1/known.mcap"]["status"] == 200
    assert items["run1/known.mcap"]["id"] == first["id"]
    bad = items["run1/bad_crc.mcap"]
    assert bad["status"] == 400 and bad["error"]["code"] == "invalid_mcap"
    assert "crc" in bad["error"]["message"].lower() and bad["id"] is None
    assert "not an MCAP file" in items["run1/notes.txt"]["error"]["message"]
    assert "empty" in items["run1/empty.mcap"]["error"]["message"]

    # Only the two new files left rows, jobs, events and blobs; nothing stays staged.
    assert _rows(live) == (3, 3, 3)
    assert _staged(live) == []
    assert live.drain() == 3  # the two, and the file uploaded alone before
    for name in ("run1/ep1.mcap", "run1/ros2.mcap"):
        episode = api.get(f"/episodes/{items[name]['id']}").json()
        assert episode["status"] == "scored", episode
        assert episode["task"] == "pick"  # the request's label, over the file's own
        assert episode["dataset"] == "pick"
    ros2_row = api.get(f"/episodes/{items['run1/ros2.mcap']['id']}").json()
    assert ros2_row["metrics"]["length"]["value"] == 60
    downloaded = api.get(f"/episodes/{items['run1/ros2.mcap']['id']}/mcap")
    assert downloaded.content == ros2


@pytest.mark.skipif(shutil.which("tar") is None, reason="no tar binary")
def test_an_archive_written_by_gnu_tar_with_directories_links_and_long_names(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    root = tmp_path / "export"
    deep = root / ("session_" + "x" * 120) / "day_2026_12_18"
    deep.mkdir(parents=True)
    (deep / ("episode_" + "0" * 120 + ".mcap")).write_bytes(episode_bytes(20, seed=3))
    (root / "top.mcap").write_bytes(episode_bytes(20, seed=4))
    (root / "latest.mcap").symlink_to("top.mcap")
    for fmt in ("gnu", "pax"):
        archive = subprocess.run(
            ["tar", f"--format={fmt}", "-cf", "-", "-C", str(tmp_path), "export"],
            check=True,
            capture_output=True,
        ).stdout
        r = api.post("/episodes/batch", content=archive, headers=TAR)
        assert r.status_code == 200, r.text
        items = _by_name(r.json())
        long_name = next(n for n in items if n.endswith(".mcap") and "episode_" in n)
        assert len(long_name) > 250  # the whole path, past ustar's 100 + 155 characters
        assert items["export/latest.mcap"]["status"] == 400
        assert "symbolic link" in items["export/latest.mcap"]["error"]["message"]
        statuses = sorted(i["status"] for n, i in items.items() if n != "export/latest.mcap")
        assert statuses == ([202, 202] if fmt == "gnu" else [200, 200])
    assert _rows(live)[0] == 2


def test_recorder_labels_from_the_dataset_config_apply_to_batch_members(
    live: Live, api: httpx.Client
) -> None:
    config = {
        "labels": {
            "success": {"record": "final_metadata", "key": "success"},
            "task": {"record": "recording_metadata", "key": "task_name"},
            "embodiment": {"record": "robot_model", "key": "name"},
        }
    }
    assert api.put("/datasets/teleop/config", json=config).status_code == 200
    rows = np.random.default_rng(5).normal(size=(50, 7))
    archive = tar_of([("a.mcap", teleop_episode(rows)), ("b.mcap", teleop_episode(rows * 2))])
    r = api.post("/episodes/batch", content=archive, headers=TAR, params={"dataset": "teleop"})
    assert r.status_code == 200, r.text
    for item in r.json()["items"]:
        episode = api.get(f"/episodes/{item['id']}").json()
        assert (episode["task"], episode["success"], episode["embodiment"]) == (
            "fold the towel",
            True,
            "so100",
        )


def test_a_damaged_archive_stops_and_names_what_was_stored_before_it(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    files = [(f"ep{i}.mcap", episode_bytes(20, seed=20 + i)) for i in range(3)]
    whole = tar_of(files)
    # Cut inside the third file: the first two were whole.
    with tarfile.open(fileobj=io.BytesIO(whole)) as t:
        cut = whole[: t.getmembers()[2].offset_data + 100]
    r = api.post("/episodes/batch", content=cut, headers=TAR)
    assert r.status_code == 400, r.text
    error = r.json()["error"]
    assert error["code"] == "invalid_archive" and "truncated" in error["message"]
    assert error["detail"]["items"] == []  # one group, not committed: nothing stored
    assert _rows(live) == (0, 0, 0) and _staged(live) == []

    monkeypatch.setattr(batch, "GROUP_MEMBERS", 1)  # each file commits as it ends
    r = api.post("/episodes/batch", content=cut, headers=TAR)
    assert r.status_code == 400
    stored = r.json()["error"]["detail"]["items"]
    assert [(i["name"], i["status"]) for i in stored] == [("ep0.mcap", 202), ("ep1.mcap", 202)]
    assert "stored before it: 2" in r.json()["error"]["message"]
    assert _rows(live) == (2, 2, 2) and _staged(live) == []
    # Sending the whole archive again: the two come back as duplicates, the third is new.
    again = api.post("/episodes/batch", content=whole, headers=TAR).json()
    assert [i["status"] for i in again["items"]] == [200, 200, 202]
    assert [i["id"] for i in again["items"][:2]] == [i["id"] for i in stored]


@pytest.mark.parametrize(
    ("body", "headers", "status", "words"),
    [
        (episode_bytes(10), TAR, 400, "one MCAP file: POST /episodes"),
        (b"", TAR, 400, "empty body"),
        (b"\0" * 1024, TAR, 400, "holds no files"),
        (b"x" * 600, TAR, 400, "not a tar archive"),
        (b"a=1", {"Content-Type": "application/x-www-form-urlencoded"}, 415, "raw body"),
    ],
)
def test_bodies_that_are_no_archive_are_refused_whole(
    live: Live, api: httpx.Client, body: bytes, headers: dict[str, str], status: int, words: str
) -> None:
    r = api.post("/episodes/batch", content=body, headers=headers)
    assert r.status_code == status, r.text
    assert words in r.json()["error"]["message"]
    assert _rows(live) == (0, 0, 0)


def test_garbage_after_the_end_of_the_archive_is_refused(live: Live, api: httpx.Client) -> None:
    archive = tar_of([("a.mcap", episode_bytes(10))])
    r = api.post("/episodes/batch", content=archive + b"more", headers=TAR)
    assert r.status_code == 400
    assert "after the end of the tar archive" in r.json()["error"]["message"]
    assert _rows(live) == (0, 0, 0) and _staged(live) == []


def test_an_archive_past_the_upload_limit_or_with_too_many_files_is_refused(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    three = tar_of([(f"{i}.mcap", episode_bytes(10, seed=i)) for i in range(3)])

    # The limit on one upload is the limit on an archive, files and framing together.
    def limit(n: int) -> None:
        monkeypatch.setattr(
            live.runtime, "settings", live.settings.model_copy(update={"max_upload_bytes": n})
        )

    limit(len(three) - 1)
    r = api.post("/episodes/batch", content=three, headers=TAR)
    assert r.status_code == 413 and "WINNOW_MAX_UPLOAD_BYTES" in r.json()["error"]["message"]
    limit(len(three))
    monkeypatch.setattr(batch, "MAX_MEMBERS", 2)
    r = api.post("/episodes/batch", content=three, headers=TAR)
    assert r.status_code == 413 and "more than 2 files" in r.json()["error"]["message"]
    assert _rows(live) == (0, 0, 0) and _staged(live) == []
    monkeypatch.setattr(batch, "MAX_MEMBERS", 3)
    assert api.post("/episodes/batch", content=three, headers=TAR).json()["stored"] == 3


def test_an_archive_larger_than_a_json_body_streams_through(live: Live, api: httpx.Client) -> None:
    files = [(f"{i}.mcap", episode_bytes(4000, seed=50 + i)) for i in range(3)]
    archive = tar_of(files)
    assert len(archive) > live.settings.max_json_bytes  # the limit on other routes' bodies
    r = api.post("/episodes/batch", content=archive, headers=TAR)
    assert r.status_code == 200, r.text
    assert r.json()["stored"] == 3


def test_an_upload_of_the_same_bytes_committing_first_turns_a_member_into_a_duplicate(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where writers do not serialise (PostgreSQL), a single upload of a member's bytes can
    commit between the batch's read for earlier copies and its transaction."""
    raced, other = episode_bytes(20, seed=31), episode_bytes(20, seed=32)
    single = api.post("/episodes", content=raced, headers=OCTET).json()
    monkeypatch.setattr("service.episodes.repository.by_shas", lambda _s, _h: {})  # read early
    r = api.post(
        "/episodes/batch", content=tar_of([("a.mcap", raced), ("b.mcap", other)]), headers=TAR
    )
    assert r.status_code == 200, r.text
    items = r.json()["items"]
    assert [i["status"] for i in items] == [200, 202]
    assert items[0]["id"] == single["id"]
    assert _rows(live) == (2, 2, 2) and _staged(live) == []


def test_a_file_without_a_dataset_is_refused_alone_and_bad_query_labels_whole(
    live: Live, api: httpx.Client
) -> None:
    archive = tar_of(
        [
            ("labelled.mcap", episode_bytes(20, seed=61)),
            ("unlabelled.mcap", episode_bytes(20, seed=62, metadata={"task": "wipe"})),
        ]
    )
    r = api.post("/episodes/batch", content=archive, headers=TAR)
    assert r.status_code == 200, r.text
    labelled, unlabelled = r.json()["items"]
    assert labelled["status"] == 202
    assert unlabelled["status"] == 422 and "dataset is required" in unlabelled["error"]["message"]
    for params in ({"dataset": "x" * 201}, {"success": "maybe"}):
        r = api.post("/episodes/batch", content=archive, headers=TAR, params=params)
        assert r.status_code == 422, r.text
    assert _rows(live) == (1, 1, 1) and _staged(live) == []


def test_a_group_whose_blobs_cannot_be_made_durable_is_not_committed(
    live: Live, api: httpx.Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    blobs = live.runtime.blobs
    made = blobs.barrier

    class Lost:
        """The store's own barrier, whose flush reports a lost write (EIO)."""

        def __init__(self) -> None:
            self.inner = made()

        def publish(self, staged: Any, sha256: str) -> None:
            self.inner.publish(staged, sha256)

        def close(self) -> None:
            self.inner.release()
            raise OSError(5, "Input/output error")

        def release(self) -> None:
            self.inner.release()

    monkeypatch.setattr(blobs, "barrier", Lost)
    files = [(f"ep{i}.mcap", episode_bytes(20, seed=40 + i)) for i in range(3)]
    r = api.post("/episodes/batch", content=tar_of(files), headers=TAR)
    assert r.status_code == 503, r.text
    assert r.json()["error"]["code"] == "storage_unavailable"
    assert _rows(live) == (0, 0, 0) and _staged(live) == []
    monkeypatch.setattr(blobs, "barrier", made)
    again = api.post("/episodes/batch", content=tar_of(files), headers=TAR)
    assert [i["status"] for i in again.json()["items"]] == [202, 202, 202]

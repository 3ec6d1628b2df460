"""rosbag2 bag folders, as `ros2 bag record -s mcap` leaves them: split into files
(`--max-bag-duration`), file-compressed, with `--custom-data`. One recording is one episode:
the uploader sends a bag folder as one MCAP, and its custom data are its labels."""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import subprocess
import sys
import typing
from pathlib import Path

import httpx
import numpy as np
import pytest
from mcap.reader import make_reader
from winnow_client import WinnowClient, rosbag2, uploader

from tests import realistic
from tests.conftest import Live
from tests.factory import smooth

ROOT = Path(__file__).resolve().parents[1]
SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
N = 300  # 6 s at 50 Hz


def _streams(seed: int = 0) -> list[tuple[str, str, np.ndarray]]:
    action = smooth(N, 7, seed=seed)
    return [
        ("/action", "std_msgs/msg/Float64MultiArray", action),
        ("/observation/state", "sensor_msgs/msg/JointState", action + 0.01),
    ]


def _summary(path: Path) -> tuple[dict[str, int], list[tuple[str, dict[str, str]]], str]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        counts: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        records = [(r.name, dict(r.metadata)) for r in reader.iter_metadata()]
        summary = reader.get_summary()
        assert summary is not None
        topics = sorted(c.topic for c in summary.channels.values())
        return counts, records, ",".join(topics)


def test_a_split_bag_is_written_as_one_file_with_its_custom_data(tmp_path: Path) -> None:
    bag = tmp_path / "pick_0001"
    files = realistic.rosbag2_bag(
        bag,
        _streams(),
        split_every=120,
        custom_data={"task": "pick the cube", "operator": "ana", "robot_id": "007", "ok": "true"},
    )
    assert [f.name for f in files] == ["pick_0001_0.mcap", "pick_0001_1.mcap", "pick_0001_2.mcap"]
    read = rosbag2.read_bag(bag)
    assert read.files == tuple(files) and read.as_recorded is None
    out = tmp_path / "out" / "pick_0001.mcap"
    rosbag2.write_episode(read, out)
    counts, records, topics = _summary(out)
    assert counts == {"/action": N, "/observation/state": N}
    assert topics == "/action,/observation/state"  # one channel a topic, not one a file
    # rosbag2's own record once (every file has it), and the custom data.
    assert records == [
        ("rosbag2", {"ROS_DISTRO": "jazzy"}),
        # Strings as rosbag2 keeps them, though yaml-cpp writes them unquoted.
        (
            "rosbag2_custom_data",
            {"task": "pick the cube", "operator": "ana", "robot_id": "007", "ok": "true"},
        ),
    ]
    assert not list(out.parent.glob(".winnow-bag-*"))  # no half-written file left
    with open(out, "rb") as f:
        header = make_reader(f).get_header()
    assert header.profile == "ros2" and "rosbag2 bag pick_0001 (3 files)" in header.library


def test_what_a_bag_folder_holds_decides_how_it_is_sent(tmp_path: Path) -> None:
    plain = tmp_path / "plain"
    (only,) = realistic.rosbag2_bag(plain, _streams())
    assert rosbag2.read_bag(plain).as_recorded == only  # sent as recorded: nothing to add
    packed = tmp_path / "packed"
    realistic.rosbag2_bag(packed, _streams(), compress_file=True)
    read = rosbag2.read_bag(packed)
    assert read.compressed and read.as_recorded is None
    rosbag2.write_episode(read, tmp_path / "packed.mcap")
    assert _summary(tmp_path / "packed.mcap")[0]["/action"] == N
    # A bag whose recording is still going on has no metadata.yaml yet.
    going = tmp_path / "going"
    (part,) = realistic.rosbag2_bag(going, _streams(), write_metadata=False)
    assert not rosbag2.is_bag(going) and rosbag2.split_file(part)
    assert not rosbag2.split_file(tmp_path / "episode_3.mcap")  # not named after its folder


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("storage_identifier: mcap", "storage_identifier: sqlite3"),
         "sqlite3 storage, not MCAP"),
        (lambda t: t.replace("_1.mcap", "_7.mcap"), "_7.mcap, listed in metadata.yaml, is missing"),
        (lambda t: t.replace('compression_mode: ""', "compression_mode: MESSAGE"),
         "per-message compression"),
        (lambda t: t.replace("relative_file_paths:", "relative_file_paths: []\n  old:"),
         "lists no files"),
        (lambda t: t + "  : [\n", "cannot be read"),
        # Aliases that a string conversion would expand without end: refused, not read.
        (lambda t: t.replace("custom_data: ~", "custom_data:\n    a: &x [1, 2]\n    b: [*x, *x]"),
         "custom_data is not a mapping of strings"),
    ],
)  # fmt: skip
def test_a_bag_that_cannot_be_sent_says_why(
    tmp_path: Path, edit: typing.Callable[[str], str], message: str
) -> None:
    bag = tmp_path / "bag"
    realistic.rosbag2_bag(bag, _streams(), split_every=200)
    meta = bag / "metadata.yaml"
    meta.write_text(edit(meta.read_text()))
    with pytest.raises(rosbag2.BagError, match=re.escape(message)):
        rosbag2.read_bag(bag)


def test_a_damaged_split_file_fails_the_bag_not_the_run(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    files = realistic.rosbag2_bag(bag, _streams(), split_every=200)
    files[1].write_bytes(files[1].read_bytes()[:100])
    with pytest.raises(rosbag2.BagError, match=re.escape("bag_1.mcap cannot be read as MCAP")):
        rosbag2.write_episode(rosbag2.read_bag(bag), tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists()


def _upload(live: Live, logs: Path, record: Path, **meta: str) -> dict[str, uploader.Outcome]:
    with WinnowClient(live.url, live.key("robot")) as c:
        up = uploader.Uploader(c, uploader.Record(record), metadata=meta)
        summary = up.run(uploader.find_files([logs]), concurrency=2)
    return {o.path.name: o for o in summary.outcomes}


@SQLITE
def test_bag_folders_upload_as_one_episode_each_and_are_skipped_after(
    live: Live, api: httpx.Client, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A recordings folder as a lab has it: bags split into three files, a one-file bag, a
    file-compressed bag, a bag left in sqlite3 storage, and a loose MCAP file."""
    logs = tmp_path / "recordings"
    custom = {"dataset": "kitchen", "task": "stack the cups", "success": "true"}
    realistic.rosbag2_bag(logs / "split", _streams(1), split_every=120, custom_data=custom)
    (plain,) = realistic.rosbag2_bag(logs / "plain", _streams(2))
    realistic.rosbag2_bag(logs / "packed", _streams(3), compress_file=True, custom_data=custom)
    realistic.rosbag2_bag(logs / "old", _streams(4))
    meta = logs / "old" / "metadata.yaml"
    meta.write_text(
        meta.read_text().replace("storage_identifier: mcap", "storage_identifier: sqlite3")
    )
    (logs / "loose.mcap").write_bytes(realistic.ros2_episode(_streams(5)))
    assert [p.name for p in uploader.find_files([logs])] == [
        "loose.mcap", "old", "packed", "plain", "split"
    ]  # fmt: skip
    record = tmp_path / "record.json"
    out = _upload(live, logs, record, dataset="fallback")
    assert {k: o.status for k, o in out.items()} == {
        "loose.mcap": "uploaded",
        "old": "failed",
        "packed": "uploaded",
        "plain": "uploaded",
        "split": "uploaded",
    }
    assert "sqlite3 storage" in out["old"].reason
    assert live.drain() >= 4
    split = api.get(f"/episodes/{out['split'].episode_id}").json()
    # The upload's dataset (a query parameter) wins; the bag's task and success are read.
    assert (split["dataset"], split["task"], split["success"]) == (
        "fallback", "stack the cups", True
    )  # fmt: skip
    sources = split["extra"]["label_sources"]
    assert sources["task"] == "rosbag2_custom_data.task"
    # One episode of every step, not three short ones.
    assert split["metrics"]["length"]["value"] == N
    packed = api.get(f"/episodes/{out['packed'].episode_id}").json()
    assert packed["metrics"]["length"]["value"] == N and packed["task"] == "stack the cups"
    # The one-file bag is the recorder's own bytes.
    sent = api.get(f"/episodes/{out['plain'].episode_id}").json()
    assert sent["sha256"] == hashlib.sha256(plain.read_bytes()).hexdigest()
    assert not (tmp_path / ".winnow-bags").exists()  # what was written for the bags is gone
    # Again: all skipped, no bag written again (the record has what each one hashed to).
    monkeypatch.setattr(uploader, "write_episode", _must_not_write)
    again = _upload(live, logs, record, dataset="fallback")
    assert {k: o.status for k, o in again.items() if k != "old"} == dict.fromkeys(
        ["loose.mcap", "packed", "plain", "split"], "skipped"
    )
    # A bag the server no longer holds is written and sent again.
    api.delete(f"/episodes/{out['split'].episode_id}", params={"note": "test"}).raise_for_status()
    monkeypatch.undo()
    with WinnowClient(live.url, live.key("robot")) as c:
        up = uploader.Uploader(
            c, uploader.Record(record), metadata={"dataset": "fallback"}, resend=True
        )
        resent = up.run([logs / "split"])
    assert [o.status for o in resent.outcomes] == ["uploaded"]


def _must_not_write(*args: object, **kw: object) -> None:
    raise AssertionError("a bag the record knows was written again")


@SQLITE
def test_without_labels_given_the_bag_custom_data_names_the_dataset(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    logs = tmp_path / "bags"
    realistic.rosbag2_bag(
        logs / "ep1",
        _streams(7),
        split_every=150,
        custom_data={"dataset": "lab_a", "operator": "kim", "success": "maybe", "scene": "s3"},
    )
    out = _upload(live, logs, tmp_path / "r.json")
    assert out["ep1"].status == "uploaded", out["ep1"].reason
    ep = api.get(f"/episodes/{out['ep1'].episode_id}").json()
    assert (ep["dataset"], ep["operator"], ep["success"]) == ("lab_a", "kim", None)
    # A success that reads as neither is unknown, and the episode says why.
    assert any("neither true nor false" in n for n in ep["extra"].get("label_notes", []))


@SQLITE
def test_watch_waits_for_the_recording_to_stop(live: Live, tmp_path: Path) -> None:
    """While rosbag2 records, the folder holds closed split files and no metadata.yaml: none
    is an episode on its own. Once the recording stops, the bag goes as one."""
    logs = tmp_path / "robot"
    bag = logs / "run_7"
    realistic.rosbag2_bag(bag, _streams(8), split_every=100, write_metadata=False)
    with WinnowClient(live.url, live.key("robot")) as c:
        up = uploader.Uploader(c, uploader.Record(tmp_path / "w.json"), metadata={"dataset": "w"})
        early = uploader.watch(logs, up, settle_s=0, poll_s=0.05, stop_after_s=0.5)
        assert early.outcomes == []
        realistic.rosbag2_bag(bag, _streams(8), split_every=100)  # stopped: metadata written
        done = uploader.watch(logs, up, settle_s=0, poll_s=0.05, max_uploads=1, stop_after_s=30)
    assert [(o.path.name, o.status) for o in done.outcomes] == [("run_7", "uploaded")]
    assert live.drain() == 1
    with live.client() as api:
        ep = api.get(f"/episodes/{done.outcomes[0].episode_id}").json()
    assert ep["metrics"]["length"]["value"] == N


def test_inspect_reads_a_bag_folder_as_one_episode(tmp_path: Path) -> None:
    bag = tmp_path / "teleop_42"
    realistic.rosbag2_bag(
        bag, _streams(9), split_every=100, custom_data={"task": "wipe", "task_name": "x"}
    )
    run = subprocess.run(
        [sys.executable, "-m", "winnow_client", "inspect", str(bag), "--json"],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT / "clients")},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["bag"]["files"] == [f"teleop_42_{i}.mcap" for i in range(3)]
    assert {t["topic"]: t["messages"] for t in report["topics"]} == {
        "/action": N,
        "/observation/state": N,
    }
    assert any("custom data ('wipe')" in r for r in report["suggested"]["reasons"])
    text = subprocess.run(
        [sys.executable, "-m", "winnow_client", "inspect", str(bag)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    assert text.startswith(f"rosbag2 bag {bag}: 3 files")
    assert io.StringIO(text).readline().rstrip().endswith("uploaded as one episode")


@SQLITE
def test_a_bag_whose_pieces_an_older_client_sent_says_so(live: Live, tmp_path: Path) -> None:
    """Before bags were one episode, each split file was sent alone. The bag sent now is
    the recording once more: the summary names the pieces, for a curator to delete."""
    logs = tmp_path / "recordings"
    pieces = realistic.rosbag2_bag(logs / "run_3", _streams(6), split_every=100)
    with WinnowClient(live.url, live.key("robot")) as c:
        old = uploader.Uploader(
            c, uploader.Record(tmp_path / "old.json"), metadata={"dataset": "d"}
        )
        ids = [o.episode_id for o in old.run(pieces).outcomes]
        up = uploader.Uploader(c, uploader.Record(tmp_path / "new.json"), metadata={"dataset": "d"})
        (outcome,) = up.run(uploader.find_files([logs])).outcomes
    assert outcome.status == "uploaded" and outcome.episode_id not in ids
    assert f"holds 3 of this bag's files as episodes of their own ({', '.join(map(str, ids))})" in (
        outcome.note
    )
    assert "note: the server also holds 3" in uploader.describe(outcome)

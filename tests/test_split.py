"""A whole teleop session recorded into one file, its demonstrations marked on a topic: a
GUI's recording flag (`std_msgs/Bool`), the instruction published at each start, an
`std_msgs/Empty` at each start. `winnow-client split` cuts it into one episode each."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import winnow_client.split as splitting
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.writer import Writer
from winnow_client import WinnowClient, uploader

from tests import realistic
from tests.conftest import Live

ROOT = Path(__file__).resolve().parents[1]
SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
HZ = 50
DEMOS = [
    (5.0, 15.0, "pick the cube"),
    (20.0, 32.0, "stack the cups"),
    (40.0, 50.0, "pick the cube"),
]
SESSION_S = 60.0
EMPTY = "std_msgs/msg/Empty"


def _session(marks: str = "bool") -> bytes:
    """60 s of joint states and commands at 50 Hz; the arm moves during each demonstration
    and rests between them. `marks`: a `/recording` Bool at 2 Hz (true during a demo, as a
    GUI republishes its state), `/instruction` String at each start, or `/episode_start`
    Empty at each start."""
    buf = io.BytesIO()
    w = Writer(buf)
    names = ("std_msgs/msg/Float64MultiArray", "sensor_msgs/msg/JointState", "std_msgs/msg/Bool")
    schemas = {n: w.register_msgdef(n, realistic.MSGDEFS[n]) for n in names}
    schemas["std_msgs/msg/String"] = w.register_msgdef(
        "std_msgs/msg/String", realistic.MSGDEFS["std_msgs/msg/String"]
    )
    schemas[EMPTY] = w.register_msgdef(EMPTY, "")
    # The robot description, latched (transient local, as rosbag2 keeps the QoS), once at
    # the start: each episode gets it, as a subscriber joining then would.
    text = schemas["std_msgs/msg/String"]
    latched = w._writer.register_channel(
        "/robot_description", "cdr", text.id, {"offered_qos_profiles": "- durability: 1"}
    )
    cdr = serialize_dynamic("std_msgs/msg/String", realistic.MSGDEFS["std_msgs/msg/String"])
    urdf = cdr["std_msgs/msg/String"]({"data": "<robot name='arm'/>"})
    w._writer.add_message(latched, realistic.T0, urdf, realistic.T0)
    pose = np.zeros(7)
    n = int(SESSION_S * HZ)
    for i in range(n):
        t_s = i / HZ
        t = realistic.T0 + i * 10**9 // HZ
        demo = next((d for d in DEMOS if d[0] <= t_s < d[1]), None)
        if demo is not None:
            phase = (t_s - demo[0]) / (demo[1] - demo[0])
            pose = np.sin(np.pi * phase) * np.linspace(0.2, 0.8, 7)
        if i % (HZ // 2) == 0 and marks == "bool":
            w.write_message(
                "/recording", schemas["std_msgs/msg/Bool"], {"data": demo is not None}, t, t
            )
        starts = [d for d in DEMOS if abs(d[0] - t_s) < 1e-9]
        for d in starts:
            if marks == "instruction":
                w.write_message(
                    "/instruction", schemas["std_msgs/msg/String"], {"data": d[2]}, t, t
                )
            elif marks == "empty":
                w.write_message("/episode_start", schemas[EMPTY], {}, t, t)
        msg = realistic.ros2_message("std_msgs/msg/Float64MultiArray", pose, i)
        w.write_message("/action", schemas["std_msgs/msg/Float64MultiArray"], msg, t, t)
        state = realistic.ros2_message("sensor_msgs/msg/JointState", pose + 0.01, i)
        w.write_message("/observation/state", schemas["sensor_msgs/msg/JointState"], state, t, t)
    w.add_metadata("episode", {"dataset": "sessions", "operator": "ana"})
    w.finish()
    return buf.getvalue()


def _counts(path: Path) -> tuple[dict[str, int], dict[str, dict[str, str]]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        counts: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        return counts, {r.name: dict(r.metadata) for r in reader.iter_metadata()}


def test_a_recording_flag_cuts_a_session_into_its_demonstrations(tmp_path: Path) -> None:
    src = tmp_path / "session.mcap"
    src.write_bytes(_session("bool"))
    done = splitting.split(src, "/recording", tmp_path / "eps")
    assert [p.name for p, _ in done] == ["session_000.mcap", "session_001.mcap", "session_002.mcap"]
    for (path, span), (a, b, _) in zip(done, DEMOS, strict=True):
        # The flag is published twice a second: each span runs from the first true to the
        # first false after it, which is where the demonstration ended.
        assert span.start_ns == realistic.T0 + int(a * 1e9)
        assert span.end_ns == realistic.T0 + int(b * 1e9)
        counts, records = _counts(path)
        assert counts["/action"] == counts["/observation/state"] == int((b - a) * HZ)
        assert counts["/robot_description"] == 1  # logged before the first episode
        assert records["episode"] == {"dataset": "sessions", "operator": "ana"}
        assert records["winnow_split"]["session"] == "session.mcap"
    assert not list((tmp_path / "eps").glob(".winnow-split-*"))


@pytest.mark.parametrize(
    ("marks", "topic"), [("instruction", "/instruction"), ("empty", "/episode_start")]
)
def test_each_start_mark_begins_an_episode(tmp_path: Path, marks: str, topic: str) -> None:
    src = tmp_path / "session.mcap"
    src.write_bytes(_session(marks))
    done = splitting.split(src, topic, tmp_path / "eps")
    starts = [span.start_ns for _, span in done]
    assert starts == [realistic.T0 + int(a * 1e9) for a, _, _ in DEMOS]
    # Each runs until the next start; the last to the end of the file.
    last = realistic.T0 + (int(SESSION_S * HZ) - 1) * 10**9 // HZ
    assert done[-1][1].end_ns == last + 1
    counts, _ = _counts(done[1][0])
    assert counts["/action"] == int((DEMOS[2][0] - DEMOS[1][0]) * HZ)
    if marks == "instruction":  # the instruction itself is in its episode: a label topic
        assert counts["/instruction"] == 1


def test_marks_that_cannot_cut_say_why(tmp_path: Path) -> None:
    src = tmp_path / "session.mcap"
    src.write_bytes(_session("bool"))
    with pytest.raises(splitting.SplitError, match="no message on /nothing"):
        splitting.split(src, "/nothing", tmp_path / "eps")
    with pytest.raises(splitting.SplitError, match="neither true nor false"):
        splitting.spans([(1, True), (2, "maybe")], 10, "level")
    assert splitting.spans([(1, False), (5, False)], 10) == []
    assert splitting.spans([(1, "yes"), (4, "no"), (6, 1)], 10) == [
        splitting.Span(1, 4),
        splitting.Span(6, 10),
    ]


@SQLITE
def test_split_episodes_upload_and_score_as_demonstrations(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    """Uploaded whole, the session was one 60 s episode with a single label; cut, each
    demonstration is an episode of its own length, labelled from its own instruction."""
    src = tmp_path / "session.mcap"
    src.write_bytes(_session("instruction"))
    out = tmp_path / "episodes"
    run = subprocess.run(
        [sys.executable, "-m", "winnow_client", "split", str(src), "--topic", "/instruction",
         "--out", str(out)],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT / "clients")},
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "3 episodes in" in run.stdout and "0.00-15.00 s (15.00 s)" in run.stdout
    config = {"labels": {"task": {"topic": "/instruction"}}}
    api.put("/datasets/sessions/config", json=config).raise_for_status()
    with WinnowClient(live.url, live.key("robot")) as c:
        up = uploader.Uploader(c, uploader.Record(tmp_path / "r.json"))
        summary = up.run(uploader.find_files([out]))
    assert [o.status for o in summary.outcomes] == ["uploaded"] * 3
    live.drain()
    got = [api.get(f"/episodes/{o.episode_id}").json() for o in summary.outcomes]
    assert [e["task"] for e in got] == [d[2] for d in DEMOS]
    assert [e["metrics"]["length"]["value"] for e in got] == [750, 1000, 1000]
    assert all(e["operator"] == "ana" and e["dataset"] == "sessions" for e in got)

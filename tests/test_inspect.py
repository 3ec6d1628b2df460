"""Inspect before mapping: what a recorder's file holds and the config that scores it, offline
and for stored episodes; a config is checked against the dataset's stored episodes first."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
from mcap.writer import Writer

from tests import realistic
from tests.conftest import Live
from tests.factory import OCTET, reasons

ROOT = Path(__file__).resolve().parents[1]


def _inspect_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """`winnow-client inspect ...` as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "winnow_client", "inspect", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=ROOT,
    )


def _ros2_with_camera() -> bytes:
    """A ROS 2 recording: joint states, joint commands (MultiArray) and a compressed camera."""
    rows = np.random.default_rng(3).normal(size=(80, 7))
    data = realistic.ros2_episode(
        [
            ("/joint_states", "sensor_msgs/msg/JointState", rows),
            ("/arm/joint_commands", "std_msgs/msg/Float64MultiArray", rows * 0.9),
        ],
        metadata={"dataset": "bags", "task": "stack the blocks"},
    )
    # Append a camera topic by rewriting with the plain writer: the same messages plus frames.
    from mcap.reader import make_reader

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros2", library="ros2bag")
    reader = make_reader(io.BytesIO(data))
    ids: dict[int, int] = {}
    for schema, channel, message in reader.iter_messages():
        if channel.id not in ids:
            assert schema is not None
            sid = w.register_schema(schema.name, schema.encoding, schema.data)
            ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
        w.add_message(ids[channel.id], message.log_time, message.data, message.publish_time)
    cam = w.register_channel(
        "/camera/wrist/compressed",
        "cdr",
        w.register_schema(
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            b"std_msgs/Header header\nstring format\nuint8[] data\n",
        ),
    )
    for i in range(10):
        t = realistic.T0 + i * 100_000_000
        w.add_message(cam, t, b"\x00\x01\x00\x00" + bytes(64), t)
    for m in reader.iter_metadata():
        w.add_metadata(m.name, dict(m.metadata))
    w.finish()
    return buf.getvalue()


def test_inspect_offline_suggests_a_config_that_scores_the_recorder(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    path = tmp_path / "teleop.mcap"
    path.write_bytes(realistic.teleop_episode(np.zeros((120, 7)), success="True"))
    run = _inspect_cli(str(path), "--json")
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    (action,) = report["topics"]
    assert action["topic"] == "/action" and len(action["fields"]) == 7
    assert action["skipped"] == ["timestamp"] and action["rate_hz"] == 50.0
    assert [m["name"] for m in report["metadata"]] == [
        "recording_metadata",
        "robot_model",
        "final_metadata",
    ]
    config = report["suggested"]["config"]
    assert config["labels"]["success"] == {"record": "final_metadata", "key": "success"}
    assert config["labels"]["task"] == {"record": "recording_metadata", "key": "task_name"}
    assert any("final_metadata.success" in r for r in report["suggested"]["reasons"])
    text = _inspect_cli(str(path))
    assert "Suggested dataset config" in text.stdout and "clock fields left out" in text.stdout
    # The suggestion, as it is, scores the recorder's file with its labels.
    assert api.put("/datasets/teleop/config", json=config).status_code == 200
    r = api.post(
        "/episodes", content=path.read_bytes(), headers=OCTET, params={"dataset": "teleop"}
    )
    assert r.json()["success"] is True and r.json()["task"] == "fold the towel"
    live.drain()
    assert api.get(f"/episodes/{r.json()['id']}").json()["status"] == "scored"
    assert "missing_stream" not in reasons(api, r.json()["id"])
    bad = tmp_path / "not.mcap"
    bad.write_bytes(b"hello")
    run = _inspect_cli(str(bad))
    assert run.returncode != 0 and "cannot be read as MCAP" in run.stderr


def test_inspect_a_stored_episode_and_map_it(live: Live, api: httpx.Client) -> None:
    r = api.post("/episodes", content=_ros2_with_camera(), headers=OCTET)
    eid = r.json()["id"]
    live.drain()
    # Nothing on the default /action topic: the flag names it and lists what the file has.
    detail = reasons(api, eid)["missing_stream"]["detail"]
    assert "/action" in detail and "/joint_states" in detail and "/camera/wrist" in detail
    report = api.get(f"/episodes/{eid}/inspect").json()
    topics = {t["topic"]: t for t in report["topics"]}
    assert topics["/camera/wrist/compressed"]["image"] is True
    assert [f["name"] for f in topics["/joint_states"]["fields"]] == realistic.JOINTS
    assert topics["/joint_states"]["rule"] == "sensor_msgs/JointState: position"
    s = report["suggested"]
    assert s["config"]["action_topic"] == "/arm/joint_commands"
    assert s["config"]["observation_topic"] == "/joint_states"
    assert s["camera_topics"] == ["/camera/wrist/compressed"]
    # A dry run says what the stored episode would decode to, and changes nothing.
    dry = api.put("/datasets/bags/config", json=s["config"], params={"dry_run": "true"})
    assert dry.status_code == 200, dry.text
    check = dry.json()["check"]
    assert check["applied"] is False and check["checked"] == 1 and check["decodes"] == 1
    assert check["episodes"][0]["dims"] == {"action": 7, "observation": 7}
    assert check["episodes"][0]["names"]["observation"] == realistic.JOINTS
    assert api.get("/datasets/bags/config").json()["action_topic"] == "/action"
    # A mapping that no stored episode decodes under is refused, naming what the files have.
    wrong = api.put("/datasets/bags/config", json={"action_topic": "/arm/joint_command"})
    assert wrong.status_code == 422
    assert "/arm/joint_commands" in wrong.json()["error"]["message"]
    assert api.get("/datasets/bags/config").json()["action_topic"] == "/action"
    ok = api.put("/datasets/bags/config", json=s["config"])
    assert ok.status_code == 200 and ok.json()["check"]["applied"] is True
    live.drain()
    assert "missing_stream" not in reasons(api, eid)
    # A mapped observation topic with no message is flagged (the default one, which many
    # datasets never log, is not: the teleop file above has none and no such flag).
    no_state = {**s["config"], "observation_topic": "/robot/state"}
    assert api.put("/datasets/bags/config", json=no_state).status_code == 200
    live.drain()
    detail = reasons(api, eid)["missing_stream"]["detail"]
    assert "observation topic /robot/state" in detail and "/joint_states" in detail


def test_config_typos_and_unknown_datasets_are_errors(live: Live, api: httpx.Client) -> None:
    r = api.put("/datasets/d/config", json={"actoin_topic": "/cmd"})
    assert r.status_code == 422
    message = r.json()["error"]["message"]
    assert "actoin_topic" in message and "action_topic" in message
    assert api.get("/datasets/nosuch/config").status_code == 404
    # A config stored before any upload is a dataset's config all the same.
    assert api.put("/datasets/early/config", json={"action_topic": "/cmd"}).status_code == 200
    assert api.get("/datasets/early/config").json()["action_topic"] == "/cmd"

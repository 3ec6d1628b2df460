"""Labels a recorder publishes on topics: a teleop GUI's language instruction on
`/instruction` (std_msgs/String, once, at the start) and a success detector's verdict on
`/episode/success` (std_msgs/Bool, at the end), in files as `ros2 bag record` writes them. A
dataset's config maps them like Metadata records; a worker reads them when it scores."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import pytest
from mcap_ros2.writer import Writer

from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.labels import LabelTopic, read_label, text_of
from service.mcapio.reader import Limits
from tests import realistic
from tests.conftest import Live
from tests.factory import OCTET, reasons, smooth

JS = "sensor_msgs/msg/JointState"
N = 120


def _bag(
    task: str | None = "pick up the red cup",
    success: list[bool] | None = None,
    metadata: dict[str, str] | None = None,
) -> bytes:
    """Joint states at 50 Hz; the instruction once at the start; the detector's verdicts (the
    last is what it decided) near the end."""
    buf = io.BytesIO()
    w = Writer(buf)
    schemas = {
        n: w.register_msgdef(n, realistic.MSGDEFS[n])
        for n in (JS, "std_msgs/msg/String", "std_msgs/msg/Bool")
    }
    rows = smooth(N, 6, seed=len(task or ""))
    t0, dt = realistic.T0, realistic.DT
    if task is not None:
        w.write_message("/instruction", schemas["std_msgs/msg/String"], {"data": task}, t0, t0)
    for i in range(N):
        msg = realistic.ros2_message(JS, rows[i], i)
        w.write_message("/joint_states", schemas[JS], msg, t0 + i * dt, t0 + i * dt)
    for k, verdict in enumerate(success or []):
        t = t0 + (N - len(success or []) + k) * dt
        w.write_message("/episode/success", schemas["std_msgs/msg/Bool"], {"data": verdict}, t, t)
    w.add_metadata("episode", metadata or {"dataset": "gui"})
    w.finish()
    return buf.getvalue()


CONFIG = {
    "action_topic": "/joint_states",
    "labels": {"task": {"topic": "/instruction"}, "success": {"topic": "/episode/success"}},
}


def test_a_label_is_the_last_value_its_topic_holds(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    path.write_bytes(_bag(success=[False, False, True]))
    wanted = {"task": LabelTopic("/instruction"), "success": LabelTopic("/episode/success")}
    ep = decode_episode(
        path, {"action": TopicMapping("/joint_states")}, Limits(64 << 20, 64 << 20), labels=wanted
    )
    assert ep.labels["task"].value == "pick up the red cup"
    assert ep.labels["task"].source == "topic:/instruction.data"
    assert ep.labels["success"].value == "true"
    assert ep.streams["action"].values.shape == (N, 6)  # the label topics are not dimensions
    # A topic the file lacks, and a field its messages lack: unknown, with a note.
    ep = decode_episode(
        path,
        {"action": TopicMapping("/joint_states")},
        Limits(64 << 20, 64 << 20),
        labels={"operator": LabelTopic("/operator"), "task": LabelTopic("/instruction", "text")},
    )
    assert ep.labels["operator"].value is None
    assert ep.labels["operator"].note == "operator: no message on /operator"
    assert ep.labels["task"].value is None and "no field 'text'" in str(ep.labels["task"].note)


def test_values_read_as_labels() -> None:
    assert [text_of(v) for v in (True, False, 3, 0.5, " go ", b"cup", "", None, [1])] == [
        "true",
        "false",
        "3",
        "0.5",
        "go",
        "cup",
        None,
        None,
        None,
    ]
    decode = {b"a": {"data": ""}, b"b": {"data": "stack"}, b"c": {"x": 1, "y": 2}}.__getitem__
    # The last message holding a value wins; an empty one after it does not erase it.
    got = read_label("task", LabelTopic("/t"), [(2, b"a", decode), (1, b"b", decode)])
    assert got.value == "stack"
    got = read_label("task", LabelTopic("/t"), [(1, b"c", decode)])
    assert got.value is None and "set `field`" in str(got.note)
    long = {b"l": {"data": "x" * 300}}.__getitem__
    got = read_label("robot_id", LabelTopic("/r"), [(1, b"l", long)])
    assert got.value is None and "over 200 characters" in str(got.note)


def test_labels_from_topics_through_the_service(live: Live, api: httpx.Client) -> None:
    r = api.put("/datasets/gui/config", json=CONFIG)
    assert r.status_code == 200, r.text
    assert r.json()["labels"] == CONFIG["labels"]  # as given: no nulls of the other form
    api.put("/datasets/gui/policy", json={"success_only": True}).raise_for_status()
    ok = api.post("/episodes", content=_bag(success=[False, True]), headers=OCTET).json()["id"]
    failed = api.post(
        "/episodes", content=_bag("stack the blocks", success=[True, False]), headers=OCTET
    ).json()["id"]
    silent = api.post("/episodes", content=_bag("wipe", success=None), headers=OCTET).json()["id"]
    given = api.post(
        "/episodes",
        content=_bag("open the drawer", success=[False]),
        headers=OCTET,
        params={"success": "true"},  # what the uploader says wins over the topic
    ).json()["id"]
    live.drain()
    got = {e: api.get(f"/episodes/{e}").json() for e in (ok, failed, silent, given)}
    assert (got[ok]["task"], got[ok]["success"]) == ("pick up the red cup", True)
    assert got[ok]["extra"]["label_sources"] == {
        "task": "topic:/instruction.data",
        "success": "topic:/episode/success.data",
    }
    assert (got[failed]["task"], got[failed]["success"]) == ("stack the blocks", False)
    assert "failed_episode" in reasons(api, failed)  # the topic's verdict is judged
    assert got[silent]["success"] is None
    assert "success: no message on /episode/success" in got[silent]["extra"]["label_notes"]
    assert got[given]["success"] is True and got[given]["extra"]["label_sources"]["success"] == (
        "query"
    )
    assert "failed_episode" not in reasons(api, ok)
    # A rescore reads them again and changes nothing.
    api.post("/datasets/gui/rescore").raise_for_status()
    live.drain()
    again = api.get(f"/episodes/{failed}").json()
    assert (again["task"], again["success"]) == ("stack the blocks", False)
    tasks = api.get("/episodes", params={"dataset": "gui", "task": "stack the blocks"}).json()
    assert [e["id"] for e in tasks["items"]] == [failed]


@pytest.mark.parametrize(
    "ref",
    [
        {"topic": "/t", "record": "r"},
        {"topic": "/t", "key": "k"},
        {"record": "r"},
        {"record": "r", "key": "k", "field": "data"},
        {"topic": ""},
        {"topic": "/t", "fields": "x"},
    ],
)
def test_a_label_reference_is_checked(api: httpx.Client, ref: dict[str, str]) -> None:
    r = api.put("/datasets/gui/config", json={"labels": {"task": ref}})
    assert r.status_code == 422, r.text


def test_inspect_suggests_the_label_topics(tmp_path: Path) -> None:
    from winnow_client.inspect import inspect

    path = tmp_path / "gui.mcap"
    path.write_bytes(_bag(success=[True]))
    suggested = inspect(path)["suggested"]
    assert suggested["config"]["labels"] == CONFIG["labels"]
    assert (
        "task: /instruction carries std_msgs/msg/String messages — its last value"
        in (suggested["reasons"])
    )
    # A task the `episode` record holds is not looked for on a topic.
    path.write_bytes(_bag(success=[True], metadata={"dataset": "gui", "task": "wipe"}))
    assert inspect(path)["suggested"]["config"]["labels"] == {
        "success": {"topic": "/episode/success"}
    }


def test_a_dry_run_says_what_the_label_topics_give(live: Live, api: httpx.Client) -> None:
    api.post("/episodes", content=_bag(success=[True]), headers=OCTET).raise_for_status()
    api.post("/episodes", content=_bag("wipe", success=None), headers=OCTET).raise_for_status()
    r = api.put("/datasets/gui/config", params={"dry_run": "true"}, json=CONFIG)
    assert r.status_code == 200, r.text
    got = {e["labels"]["task"]: e for e in r.json()["check"]["episodes"]}
    assert got["pick up the red cup"]["labels"]["success"] == "true"
    assert got["wipe"]["labels"]["success"] is None
    assert got["wipe"]["label_notes"] == ["success: no message on /episode/success"]


def test_a_busy_label_topic_is_read_from_its_latest_messages(tmp_path: Path) -> None:
    """A status topic at the rate of the arm, split over many chunks: the last value wins,
    and only the latest messages are copied out."""
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=4096)
    js = w.register_msgdef(JS, realistic.MSGDEFS[JS])
    status = w.register_msgdef("std_msgs/msg/String", realistic.MSGDEFS["std_msgs/msg/String"])
    rows = smooth(600, 6, seed=1)
    for i in range(600):
        t = realistic.T0 + i * realistic.DT
        w.write_message("/joint_states", js, realistic.ros2_message(JS, rows[i], i), t, t)
        text = f"phase {i}" if i < 590 else ""  # the last ten say nothing
        w.write_message("/status", status, {"data": text}, t, t)
    w.finish()
    path = tmp_path / "busy.mcap"
    path.write_bytes(buf.getvalue())
    ep = decode_episode(
        path,
        {"action": TopicMapping("/joint_states")},
        Limits(64 << 20, 64 << 20),
        labels={"task": LabelTopic("/status")},
    )
    assert ep.labels["task"].value == "phase 589"

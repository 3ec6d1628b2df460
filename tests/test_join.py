"""Topics joined onto a role's main topic: an arm's commands on one topic and its gripper's on
another, published only when it changes, held onto the arm's steps alike on the server and in
the client; a recording without the gripper's topic is flagged, not mixed in."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import numpy as np
from mcap_ros2.writer import Writer
from winnow_client import WinnowClient
from winnow_client.dataset import ManifestDataset
from winnow_client.dataset import decode as client_decode
from winnow_client.join import held, join

from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from tests import realistic
from tests.conftest import ADMIN_KEY, Live
from tests.factory import reasons

LIMITS = Limits(64 << 20, 64 << 20)
MULTI = "std_msgs/msg/Float64MultiArray"
ARM = "/arm_controller/commands"
GRIPPER = "/gripper/command"
JOINED = {"action_topic": ARM, "action_join": [{"topic": GRIPPER}]}


def arm_and_gripper(arm: np.ndarray, changes: list[tuple[int, float]], **meta: str) -> bytes:
    """The arm's 6 joint commands at 50 Hz, and the gripper's opening (one value) published
    only when the operator changes it: `changes` as (step, value), 3 ms after that step."""
    buf = io.BytesIO()
    w = Writer(buf)
    schema = w.register_msgdef(MULTI, realistic.MSGDEFS[MULTI])
    pending = sorted(changes)
    for i, row in enumerate(arm):
        t = realistic.T0 + i * realistic.DT
        w.write_message(
            ARM, schema, realistic.ros2_message(MULTI, row, i), log_time=t, publish_time=t
        )
        while pending and pending[0][0] == i:
            _, value = pending.pop(0)
            msg = realistic.ros2_message(MULTI, np.array([value]), i)
            w.write_message(GRIPPER, schema, msg, log_time=t + 3_000_000, publish_time=t)
    if meta:
        w.add_metadata("episode", meta)
    w.finish()
    return buf.getvalue()


def expected(arm: np.ndarray, changes: list[tuple[int, float]]) -> np.ndarray:
    """What a held gripper column is at each arm step (its first value before it)."""
    gripper = np.empty(len(arm))
    value = changes[0][1]
    for i in range(len(arm)):
        value = next((v for s, v in reversed(changes) if s < i), value)
        gripper[i] = value
    return np.column_stack([arm, gripper])


def test_joined_names_keep_joints_and_say_whose_positions() -> None:
    steps = np.array([0, 10], dtype=np.int64)
    one = (steps, np.ones((2, 1)))
    joined = join(
        steps,
        np.zeros((2, 2)),
        ["elbow", "wrist"],
        [
            ("/g", *one, ["data[0]"], "hold"),
            ("/h", *one, ["finger"], "hold"),
            ("/k", *one, ["wrist"], "hold"),
        ],
    )
    assert joined.names == ["elbow", "wrist", "/g:data[0]", "finger", "/k:wrist"]


def test_held_takes_the_latest_value_at_or_before_each_step() -> None:
    values, before = held(np.array([0, 10, 20, 30]), np.array([5, 20]), np.array([[1.0], [2.0]]))
    assert values[:, 0].tolist() == [1.0, 1.0, 2.0, 2.0] and before == 1


def test_a_gripper_on_its_own_topic_is_held_onto_the_arms_steps(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    arm = np.cumsum(rng.normal(0, 0.01, (200, 6)), axis=0)
    changes = [(25, 0.08), (90, 0.0), (150, 0.04)]  # open late, close, half open
    path = tmp_path / "e.mcap"
    path.write_bytes(arm_and_gripper(arm, changes))
    mapping = {"action": TopicMapping(ARM, join=(TopicMapping(GRIPPER),))}
    ep = decode_episode(path, mapping, LIMITS)
    action = ep.streams["action"]
    np.testing.assert_array_equal(action.values, expected(arm, changes))
    assert list(action.names) == [*(f"data[{i}]" for i in range(6)), f"{GRIPPER}:data[0]"]
    assert len(action) == 200 and ep.decoders["action"] == "fast"
    info = ep.decoding["action"]
    assert info["joined"][0]["topic"] == GRIPPER and info["joined"][0]["names"] == ["data[0]"]
    assert any("first value is held over the 26 steps" in n for n in info["notes"])
    _, actions, _, _ = client_decode(path, ARM, action_join=[(GRIPPER, None)])
    np.testing.assert_array_equal(actions, action.values)
    # The gripper's topic absent: the episode is decoded without it and says which is missing.
    alone = tmp_path / "alone.mcap"
    alone.write_bytes(realistic.ros2_episode([(ARM, MULTI, arm)]))
    ep = decode_episode(alone, mapping, LIMITS)
    assert ep.missing_joined == {"action": [GRIPPER]} and ep.streams["action"].values.shape[1] == 6


def test_joined_log_times_are_put_on_the_steps_clock(tmp_path: Path) -> None:
    """The arm's states timed by their header stamps (the robot's clock), the gripper's
    commands (no header) by the recorder's log times, and the recorder's clock 3 s ahead of
    the robot's (no time sync between the two computers), with bursty delivery on top: the
    gripper lands on the steps it was commanded at, not 150 steps later (past the end)."""
    rng = np.random.default_rng(5)
    arm = np.cumsum(rng.normal(0, 0.01, (120, 6)), axis=0)
    changes = [(20, 0.08), (70, 0.0)]
    skew = 3_000_000_000
    js, topic = "sensor_msgs/msg/JointState", "/joint_states"
    buf = io.BytesIO()
    w = Writer(buf)
    arm_schema = w.register_msgdef(js, realistic.MSGDEFS[js])
    grip_schema = w.register_msgdef(MULTI, realistic.MSGDEFS[MULTI])
    pending = sorted(changes)
    for i, row in enumerate(arm):
        stamp = realistic.T0 + i * realistic.DT
        received = stamp + skew + (4 - i % 5) * 4_000_000  # bursts of five
        msg = realistic.ros2_message(js, row, i, realistic.JOINTS[:6])
        w.write_message(topic, arm_schema, msg, log_time=received, publish_time=received)
        while pending and pending[0][0] == i:
            _, value = pending.pop(0)
            g = realistic.ros2_message(MULTI, np.array([value]), i)
            at = stamp + skew + 8_000_000 + 3_000_000  # the arm's median delay, then 3 ms
            w.write_message(GRIPPER, grip_schema, g, log_time=at, publish_time=at)
    w.finish()
    path = tmp_path / "skewed.mcap"
    path.write_bytes(buf.getvalue())
    joined = (TopicMapping(GRIPPER),)
    mapping = {"action": TopicMapping(topic, join=joined, clock="header.stamp")}
    for fast in (True, False):
        ep = decode_episode(path, mapping, LIMITS, fast=fast)
        np.testing.assert_array_equal(ep.streams["action"].values, expected(arm, changes))
        info = ep.decoding["action"]
        assert 3000 < info["clock_offset_ns"] / 1e6 < 3020
        assert any("put on header.stamp by the main topic's offset" in n for n in info["notes"])
    _, actions, _, _ = client_decode(
        path, topic, action_join=[(GRIPPER, None)], action_clock="header.stamp"
    )
    np.testing.assert_array_equal(actions, expected(arm, changes))
    # On log time throughout, nothing is shifted: both topics were logged by one clock.
    ep = decode_episode(path, {"action": TopicMapping(topic, join=joined)}, LIMITS)
    assert "clock_offset_ns" not in ep.decoding["action"]


def test_a_sensor_at_another_rate_is_interpolated_not_held(tmp_path: Path) -> None:
    """Observations: a gripper's position sampled at 10 Hz joined onto an arm's 50 Hz states
    is interpolated between its samples by default (held, it would read as a staircase whose
    every stair is a jerk); a dataset can ask for either fill on either role."""
    rng = np.random.default_rng(3)
    arm = np.cumsum(rng.normal(0, 0.01, (100, 6)), axis=0)
    every_5th = [(i, 0.04 + 0.04 * np.sin(i / 15)) for i in range(0, 100, 5)]
    path = tmp_path / "e.mcap"
    path.write_bytes(arm_and_gripper(arm, every_5th))
    joined = (TopicMapping(GRIPPER),)
    ep = decode_episode(path, {"observation": TopicMapping(ARM, join=joined)}, LIMITS)
    got = ep.streams["observation"].values[:, 6]
    t = np.arange(100) * realistic.DT
    ts = np.array([i * realistic.DT + 3_000_000 for i, _ in every_5th])
    np.testing.assert_allclose(got, np.interp(t, ts, [v for _, v in every_5th]))
    assert np.count_nonzero(np.diff(got)) > 90  # no staircase
    _, _, obs, _ = client_decode(path, "/none", ARM, observation_join=[(GRIPPER, None)])
    assert obs is not None
    np.testing.assert_array_equal(obs, ep.streams["observation"].values)
    # Held on request: the staircase, as the commands were.
    hold = (TopicMapping(GRIPPER, fill="hold"),)
    ep = decode_episode(path, {"observation": TopicMapping(ARM, join=hold)}, LIMITS)
    assert np.count_nonzero(np.diff(ep.streams["observation"].values[:, 6])) == 19
    _, _, obs, _ = client_decode(path, "/none", ARM, observation_join=[(GRIPPER, None, "hold")])
    np.testing.assert_array_equal(obs, ep.streams["observation"].values)


def test_a_dataset_joins_its_gripper_topic_and_flags_a_recording_without_it(
    live: Live, tmp_path: Path
) -> None:
    rng = np.random.default_rng(2)
    meta = {"dataset": "bench_arm", "task": "pour", "success": "true"}
    truth: dict[str, np.ndarray] = {}
    with WinnowClient(live.url, ADMIN_KEY) as c:
        c.http.put("/datasets/bench_arm/config", json=JOINED).raise_for_status()
        for k in range(3):
            arm = np.cumsum(rng.normal(0, 0.01, (150, 6)), axis=0)
            changes = [(0, 0.08), (60 + k, 0.0)]
            truth[c.upload(arm_and_gripper(arm, changes, **meta))["id"]] = expected(arm, changes)
            if k == 0:
                live.drain()  # pins the dimension order with the gripper in it
        arm = np.cumsum(rng.normal(0, 0.01, (150, 6)), axis=0)
        lost = c.upload(realistic.ros2_episode([(ARM, MULTI, arm)], metadata=meta))["id"]
        live.drain()
        cfg = c.http.get("/datasets/bench_arm/config").json()
        assert cfg["action_join"] == [{"topic": GRIPPER, "field": None, "fill": None}]
        assert cfg["action_names"][-1] == f"{GRIPPER}:data[0]"
        for eid in truth:
            assert reasons(c.http, eid) == {}, reasons(c.http, eid)
        flags = reasons(c.http, lost)
        assert f"no messages on {GRIPPER}, joined to the actions" in str(flags["missing_stream"])
        assert "missing /gripper/command:data[0]" in str(flags["dimension_mismatch"]["detail"])
        manifest = c.mix(datasets=["bench_arm"], n=6, seed=3)
        assert manifest["mappings"]["bench_arm"]["action"]["join"] == [
            {"topic": GRIPPER, "field": None, "fill": "hold"}
        ]
        got = list(ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"))
        assert got and {g.episode_id for g in got} <= set(truth)
        for g in got:
            np.testing.assert_array_equal(g.actions, truth[g.episode_id])
        # Leaving the join out reads the arm alone again: a new source, pinned afresh.
        r = c.http.put("/datasets/bench_arm/config", json={"action_topic": ARM})
        assert r.status_code == 200 and r.json()["action_names"] is None


def test_joins_are_validated(api: httpx.Client) -> None:
    for body in (
        {"action_topic": ARM, "action_join": [{"topic": ARM}]},
        {"action_topic": ARM, "action_join": [{"topic": GRIPPER}, {"topic": GRIPPER}]},
        {"action_join": [{"topic": f"/t{i}"} for i in range(9)]},
        {"action_join": [{"topic": ""}]},
        {"action_join": [{"topic": GRIPPER, "fields": "x"}]},
        {"action_join": [GRIPPER]},
        {"action_join": [{"topic": "/a\x00b"}]},
        {"action_join": [{"topic": GRIPPER, "field": "x\x00"}]},
        {"action_join": [{"topic": GRIPPER, "fill": "nearest"}]},
    ):
        r = api.put("/datasets/nothing/config", json=body)
        assert r.status_code == 422, (body, r.text[:300])


def test_a_topic_override_drops_the_datasets_settings_for_that_role(tmp_path: Path) -> None:
    role = {"topic": ARM, "field": "data", "names": ["a"], "join": [{"topic": GRIPPER}]}
    mappings = {
        "d": {"action": {**role, "drop": ["b"], "clock": "header.stamp"}, "observation": role}
    }
    body = {"entries": [], "mappings": mappings}
    m = ManifestDataset(body, cache_dir=tmp_path, action_topic="/other").mapping("d")
    assert (m.action_topic, m.action_field, m.action_names, m.action_join) == (
        "/other",
        None,
        None,
        (),
    )
    assert (m.action_drop, m.action_clock) == ((), None)
    assert m.observation_topic == ARM and m.observation_join == ((GRIPPER, None, None),)

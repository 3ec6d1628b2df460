"""Real messages decode to the values a user means, on the server and in the client alike.

Files are shaped like real recorders' (tests/realistic.py): ROS 2 well-known types written by
mcap_ros2 with full message definitions, rosbag-serialised ROS 1, and a teleop recorder's JSON.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from winnow_client.dataset import decode as client_decode

from service.mcapio.decode import DecodedEpisode, TopicMapping, decode_episode
from service.mcapio.reader import Limits
from tests import realistic
from tests.factory import episode_bytes

LIMITS = Limits(256 << 20, 64 << 20)
RNG = np.random.default_rng(11)


def _decode(
    tmp_path: Path, data: bytes, topic: str, field: str | None = None, *, fast: bool = True
) -> DecodedEpisode:
    path = tmp_path / "e.mcap"
    path.write_bytes(data)
    return decode_episode(path, {"action": TopicMapping(topic, field)}, LIMITS, fast=fast)


@pytest.mark.parametrize(
    ("schema", "width", "names"),
    [
        ("std_msgs/msg/Float64MultiArray", 7, [f"data[{i}]" for i in range(7)]),
        ("sensor_msgs/msg/JointState", 7, realistic.JOINTS),
        ("trajectory_msgs/msg/JointTrajectory", 6, realistic.JOINTS[:6]),
        (
            "geometry_msgs/msg/TwistStamped",
            6,
            ["linear.x", "linear.y", "linear.z", "angular.x", "angular.y", "angular.z"],
        ),
        (
            "geometry_msgs/msg/PoseStamped",
            7,
            [
                "position.x",
                "position.y",
                "position.z",
                "orientation.x",
                "orientation.y",
                "orientation.z",
                "orientation.w",
            ],
        ),
        (
            "geometry_msgs/msg/WrenchStamped",
            6,
            ["force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z"],
        ),
        ("sensor_msgs/msg/Joy", 4, [f"axes[{i}]" for i in range(4)]),
        (
            "sensor_msgs/msg/Imu",
            10,
            [f"orientation.{c}" for c in "xyzw"]
            + [f"angular_velocity.{c}" for c in "xyz"]
            + [f"linear_acceleration.{c}" for c in "xyz"],
        ),
        (
            "nav_msgs/msg/Odometry",
            13,
            [f"position.{c}" for c in "xyz"]
            + [f"orientation.{c}" for c in "xyzw"]
            + [f"linear.{c}" for c in "xyz"]
            + [f"angular.{c}" for c in "xyz"],
        ),
    ],
)
def test_well_known_ros2_types_decode_to_what_the_user_means(
    tmp_path: Path, schema: str, width: int, names: list[str]
) -> None:
    rows = RNG.normal(size=(120, width))
    data = realistic.ros2_episode([("/cmd", schema, rows)])
    for fast in (True, False):
        ep = _decode(tmp_path, data, "/cmd", fast=fast)
        action = ep.streams["action"]
        # A MultiArray's layout and every header stamp are never dimensions.
        assert action.values.shape == (120, width)
        expected = np.float32(rows).astype(np.float64) if schema.endswith("Joy") else rows
        np.testing.assert_array_equal(action.values, expected)
        assert list(action.names) == names
    info = ep.decoding["action"]
    assert info["names"] == names and info["schema"] == schema
    assert schema.replace("/msg/", "/") in info["rule"], info  # the well-known default


def test_joint_state_velocity_is_selectable_and_named_by_joint(tmp_path: Path) -> None:
    rows = RNG.normal(size=(50, 7))
    data = realistic.ros2_episode([("/joint_states", "sensor_msgs/msg/JointState", rows)])
    ep = _decode(tmp_path, data, "/joint_states", "velocity")
    np.testing.assert_array_equal(ep.streams["action"].values, rows * 0.5)
    assert list(ep.streams["action"].names) == realistic.JOINTS


def test_a_joint_trajectory_is_its_first_points_positions_named_by_joint(tmp_path: Path) -> None:
    """A trajectory controller's commands: each message's first point is the next setpoint,
    whatever else it carries (a planner's later points, or none of them), and the joints may
    come in any order, message by message."""
    from mcap_ros2.writer import Writer

    rows = RNG.normal(size=(90, 6))
    joints = realistic.JOINTS[:6]
    buf = tmp_path / "traj.mcap"
    with open(buf, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(
            "trajectory_msgs/msg/JointTrajectory",
            realistic.MSGDEFS["trajectory_msgs/msg/JointTrajectory"],
        )
        for i, row in enumerate(rows):
            order = joints[::-1] if i % 10 == 3 else joints
            values = [float(row[joints.index(j)]) for j in order]
            points = [
                {
                    "positions": [v + k for v in values],
                    "velocities": [],
                    "accelerations": [],
                    "effort": [],
                    "time_from_start": {"sec": k, "nanosec": 0},
                }
                for k in range(1 + i % 4)  # 1 to 4 points: later ones are a plan
            ]
            msg = {"header": realistic._stamp(i), "joint_names": order, "points": points}
            t = realistic.T0 + i * realistic.DT
            w.write_message("/cmd", schema, msg, log_time=t, publish_time=t)
        w.finish()
    ep = decode_episode(buf, {"action": TopicMapping("/cmd")}, LIMITS)
    np.testing.assert_array_equal(ep.streams["action"].values, rows)
    assert list(ep.streams["action"].names) == joints
    assert "points.0.positions" in ep.decoding["action"]["rule"]
    _, actions, _, _ = client_decode(buf, "/cmd")
    np.testing.assert_array_equal(actions, rows)


CONTROLLER_STATE = "control_msgs/msg/JointTrajectoryControllerState"
# The same type before ROS 2 Humble (Foxy, Galactic; ROS 1 alike): desired, actual, error.
FOXY_CONTROLLER_STATE = (
    "std_msgs/Header header\nstring[] joint_names\n"
    "trajectory_msgs/JointTrajectoryPoint desired\n"
    "trajectory_msgs/JointTrajectoryPoint actual\n"
    "trajectory_msgs/JointTrajectoryPoint error\n"
    + realistic.SEP
    + realistic.HEADER
    + realistic.SEP
    + realistic.TRAJECTORY_POINT
)


def test_a_trajectory_controllers_state_is_the_joints_as_measured(tmp_path: Path) -> None:
    """ros2_control's `~/controller_state` as a dataset's state: the measured positions,
    named by joint, not the 48 numbers of setpoint, measurement, error and velocities that
    every numeric field would make of it; the others by selector."""
    rows = RNG.normal(size=(80, 6))
    joints = realistic.JOINTS[:6]
    topic = "/joint_trajectory_controller/controller_state"
    data = realistic.ros2_episode([(topic, CONTROLLER_STATE, rows)])
    for fast in (True, False):
        ep = _decode(tmp_path, data, topic, fast=fast)
        np.testing.assert_array_equal(ep.streams["action"].values, rows)
        assert list(ep.streams["action"].names) == joints
        assert "feedback.positions" in ep.decoding["action"]["rule"]
        assert ep.decoders["action"] == ("fast" if fast else "generic")
    ep = _decode(tmp_path, data, topic, "reference.positions")
    np.testing.assert_allclose(ep.streams["action"].values, rows + 0.01)
    assert list(ep.streams["action"].names) == joints
    ep = _decode(tmp_path, data, topic, "feedback.velocities")
    np.testing.assert_array_equal(ep.streams["action"].values, rows * 0.5)
    path = tmp_path / "state.mcap"
    path.write_bytes(data)
    _, actions, _, _ = client_decode(path, topic)
    np.testing.assert_array_equal(actions, rows)


def test_a_controller_state_from_before_humble_reads_actual(tmp_path: Path) -> None:
    from mcap_ros2.writer import Writer

    rows = RNG.normal(size=(40, 6))
    joints = realistic.JOINTS[:6]
    path = tmp_path / "foxy.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(CONTROLLER_STATE, FOXY_CONTROLLER_STATE)
        for i, row in enumerate(rows):
            full = realistic.ros2_message(CONTROLLER_STATE, row, i, joints)
            msg = {k: full[k] for k in ("header", "joint_names", "desired", "actual", "error")}
            t = realistic.T0 + i * realistic.DT
            w.write_message("/state", schema, msg, log_time=t, publish_time=t)
        w.finish()
    for fast in (True, False):
        ep = decode_episode(path, {"observation": TopicMapping("/state")}, LIMITS, fast=fast)
        np.testing.assert_array_equal(ep.streams["observation"].values, rows)
        assert list(ep.streams["observation"].names) == joints
    assert "actual.positions in older messages" in ep.decoding["observation"]["rule"]
    _, actions, _, _ = client_decode(path, "/state")
    np.testing.assert_array_equal(actions, rows)


def test_ros1_joint_state_defaults_to_position(tmp_path: Path) -> None:
    rows = RNG.normal(size=(80, 6))
    ep = _decode(tmp_path, realistic.ros1_episode(rows), "/joint_states")
    np.testing.assert_array_equal(ep.streams["action"].values, rows)
    assert list(ep.streams["action"].names) == realistic.JOINTS[:6]


def test_a_joint_states_topic_fed_by_two_drivers_is_read_by_joint_name(tmp_path: Path) -> None:
    """The arm's driver at 50 Hz and the gripper's at 10 Hz on one `/joint_states`, and some
    arm messages listing the joints in reverse: each step is an arm message, its joints read
    by name, the gripper interpolated in time between its own messages."""
    arm = np.cumsum(RNG.normal(scale=0.01, size=(100, 6)), axis=0)
    gripper = np.linspace(0.0, 0.08, 20)
    data = realistic.shared_joint_states(arm, gripper, reorder_every=9)
    for fast in (True, False):
        ep = _decode(tmp_path, data, "/joint_states", fast=fast)
        action = ep.streams["action"]
        assert action.names == (*realistic.JOINTS[:6], "finger_joint")
        np.testing.assert_array_equal(
            action.log_time_ns, realistic.T0 + np.arange(100) * realistic.DT
        )
        np.testing.assert_array_equal(action.values[:, :6], arm)  # by name, not by position
        # The gripper's messages come 1 ms after the arm's every fifth step.
        t_gripper = np.arange(20) * 5 * realistic.DT + 10**6
        expected = np.interp(np.arange(100) * realistic.DT, t_gripper, gripper)
        np.testing.assert_allclose(action.values[:, 6], expected, rtol=0, atol=1e-12)
        (note,) = ep.decoding["action"]["notes"]
        assert "2 different joint sets" in note and "finger_joint" in note
        assert "different orders" in note
    # velocity: the gripper's messages leave it empty, so only the arm's count.
    ep = _decode(tmp_path, data, "/joint_states", "velocity")
    np.testing.assert_array_equal(ep.streams["action"].values, arm * 0.5)
    assert ep.streams["action"].names == tuple(realistic.JOINTS[:6])
    assert "20 messages name joints but leave this field empty" in ep.decoding["action"]["notes"][0]


def test_a_local_export_reads_shared_joint_states_and_crashed_files_like_the_server(
    tmp_path: Path,
) -> None:
    """`winnow-client export` from local files (no server) reads the same arrays."""
    from winnow_client.export.local import read

    data = realistic.shared_joint_states(
        RNG.normal(size=(60, 6)), RNG.uniform(size=12), chunk_size=2048
    )
    for name, body in (("whole", data), ("cut", data[: len(data) * 2 // 3])):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(body)
        ep = decode_episode(path, {"action": TopicMapping("/joint_states")}, LIMITS)
        local = read(path, action_topic="/joint_states", observation_topic="/none")
        np.testing.assert_array_equal(local.action, ep.streams["action"].values)
        np.testing.assert_array_equal(local.action_ns, ep.streams["action"].log_time_ns)
        assert local.action.shape[1] == 7 and (name == "whole") == (ep.read_path != "truncated")


def test_by_name_stays_bounded_on_hostile_joint_names() -> None:
    """Every message a new joint name would make a matrix of messages × names: refused past
    MAX_JOINTS. Many small sets are summarised, not listed one by one."""
    from winnow_client.joints import MAX_JOINTS, by_name

    n = MAX_JOINTS + 1
    with pytest.raises(ValueError, match=f"name {n} distinct joints; at most {MAX_JOINTS}"):
        by_name(np.arange(n), [(f"j{i}",) for i in range(n)], [[0.0]] * n)
    names = [("arm_a", "arm_b")] * 20 + [(f"tool{i}",) for i in range(10)]
    got = by_name(np.arange(30), names, [[0.0, 1.0]] * 20 + [[2.0]] * 10)
    assert got is not None and got.values.shape == (20, 12)
    assert "11 different joint sets" in got.note and "; and 7 more)" in got.note


def test_joint_names_that_do_not_match_the_values_are_refused(tmp_path: Path) -> None:
    from mcap_ros2.writer import Writer

    from service.mcapio.decode import DecodeError

    path = tmp_path / "e.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(
            "sensor_msgs/msg/JointState", realistic.MSGDEFS["sensor_msgs/msg/JointState"]
        )
        for i, names in enumerate([["a", "b"], ["c"], ["c", "d"]]):
            msg = {"header": realistic._stamp(i), "name": names, "position": [0.0, 1.0]}
            w.write_message("/js", schema, msg | {"velocity": [], "effort": []}, log_time=i)
        w.finish()
    with pytest.raises(DecodeError, match=r"'/js': message 1 lists 1 joint names .* for 2 values"):
        decode_episode(path, {"action": TopicMapping("/js")}, LIMITS)


def test_a_topic_with_no_value_under_its_rule_says_which_field_has_them(tmp_path: Path) -> None:
    """A velocity-controlled arm publishes JointState with `position` empty: the default rule
    finds nothing. That is an error naming the field that has values, not an episode of zero
    dimensions flagged "never changes (all zeros)"."""
    from mcap.writer import Writer as McapWriter
    from mcap_ros2.writer import Writer

    from service.mcapio.decode import DecodeError

    path = tmp_path / "e.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(
            "sensor_msgs/msg/JointState", realistic.MSGDEFS["sensor_msgs/msg/JointState"]
        )
        for i in range(50):
            msg = {"header": realistic._stamp(i), "name": realistic.JOINTS[:6], "position": []}
            msg |= {"velocity": RNG.normal(size=6).tolist(), "effort": []}
            w.write_message("/joint_states", schema, msg, log_time=realistic.T0 + i * realistic.DT)
        w.finish()
    with pytest.raises(DecodeError, match=r"'velocity' holds 6: set the dataset's action_field"):
        decode_episode(path, {"action": TopicMapping("/joint_states")}, LIMITS)
    velocity = decode_episode(path, {"action": TopicMapping("/joint_states", "velocity")}, LIMITS)
    assert velocity.streams["action"].values.shape == (50, 6)
    # JSON with nothing but a clock and a label.
    with open(path, "wb") as f:
        j = McapWriter(f)
        j.start()
        sid = j.register_schema("status", "jsonschema", b"{}")
        cid = j.register_channel("/status", "json", sid)
        for i in range(20):
            j.add_message(cid, i, b'{"timestamp": %d, "mode": "teleop"}' % i, i)
        j.finish()
    with pytest.raises(DecodeError, match="'/status': no message has a value under every numeric"):
        decode_episode(path, {"observation": TopicMapping("/status")}, LIMITS)


def test_a_teleop_timestamp_is_not_an_action_dimension(tmp_path: Path) -> None:
    data = realistic.teleop_episode(np.zeros((200, 7)))
    for fast in (True, False):
        ep = _decode(tmp_path, data, "/action", fast=fast)
        values = ep.streams["action"].values
        assert values.shape == (200, 7) and not values.any()  # not 9, no 1.7e9 column
    assert ep.decoding["action"]["skipped"] == ["timestamp"]
    assert ep.decoding["action"]["names"] == [f"data[{i}]" for i in range(7)]


def test_an_ambiguous_clock_is_kept_and_named_in_the_notes(tmp_path: Path) -> None:
    import io
    import json

    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="x")
    cid = w.register_channel("/action", "json", w.register_schema("x", "jsonschema", b"{}"))
    for i in range(30):
        t = realistic.T0 + i * realistic.DT
        msg = {"t_wall": t / 1e9, "counter": i, "cmd": [0.1 * i, 0.2]}
        w.add_message(cid, t, json.dumps(msg).encode(), t)
    w.finish()
    ep = _decode(tmp_path, buf.getvalue(), "/action")
    assert ep.streams["action"].values.shape == (30, 4)
    notes = " ".join(ep.decoding["action"]["notes"])
    assert "t_wall looks like a clock" in notes and "counter counts up by one" in notes


def test_suspicious_dims_checks_every_row_of_a_candidate() -> None:
    from winnow_client.vectors import suspicious_dims

    n = 50
    t = 1.7e9 + np.arange(n) * 0.02
    counter = np.arange(n, dtype=float) + 7
    values = np.column_stack(
        [
            t,  # a clock
            counter,  # a counter
            np.where(np.arange(n) < 40, t, 5.0),  # starts like a clock, leaves the range
            np.where(np.arange(n) == 30, counter + 2, counter),  # a counter that skips
            counter + 0.5,  # steps of one, not whole numbers
            np.where(np.arange(n) == 10, np.nan, t),  # a clock with a NaN: not judged
            np.sin(np.arange(n)),  # a signal
        ]
    )
    names = ["a", "b", "c", "d", "e", "f", "g"]
    notes = suspicious_dims(names, values)
    assert [note.split()[0] for note in notes] == ["a", "b"]
    assert "clock" in notes[0] and "counts up" in notes[1]
    assert suspicious_dims(names[:2], values[:, [6, 1]]) == [
        "b counts up by one each message (a sequence counter?)"
    ]
    assert suspicious_dims(["x"], np.sin(np.arange(n))[:, None]) == []


CASES = [
    ("json", "/action", None, lambda: episode_bytes(60, encoding="json")),
    ("cdr", "/action", None, lambda: episode_bytes(60, encoding="ros2")),
    ("protobuf", "/action", None, lambda: episode_bytes(60, encoding="protobuf")),
    ("ros1", "/action", None, lambda: episode_bytes(60, encoding="ros1")),
    (
        "cdr-multiarray",
        "/cmd",
        None,
        lambda: realistic.ros2_episode(
            [("/cmd", "std_msgs/msg/Float64MultiArray", RNG.normal(size=(60, 7)))]
        ),
    ),
    (
        "cdr-jointstate-velocity",
        "/joint_states",
        "velocity",
        lambda: realistic.ros2_episode(
            [("/joint_states", "sensor_msgs/msg/JointState", RNG.normal(size=(60, 7)))]
        ),
    ),
    (
        "cdr-twist-selector",
        "/twist",
        "twist.angular",
        lambda: realistic.ros2_episode(
            [("/twist", "geometry_msgs/msg/TwistStamped", RNG.normal(size=(60, 6)))]
        ),
    ),
    (
        "ros1-jointstate",
        "/joint_states",
        None,
        lambda: realistic.ros1_episode(RNG.normal(size=(60, 6))),
    ),
    ("json-teleop", "/action", None, lambda: realistic.teleop_episode(RNG.normal(size=(60, 7)))),
    (
        "cdr-shared-joint-states",
        "/joint_states",
        None,
        lambda: realistic.shared_joint_states(
            RNG.normal(size=(60, 6)), RNG.uniform(size=12), reorder_every=7
        ),
    ),
    (
        "cdr-joint-trajectory-velocities",
        "/cmd",
        "points.0.velocities",
        lambda: realistic.ros2_episode(
            [("/cmd", "trajectory_msgs/msg/JointTrajectory", RNG.normal(size=(60, 6)))]
        ),
    ),
    (
        "cdr-shared-joint-states-velocity",
        "/joint_states",
        "velocity",
        lambda: realistic.shared_joint_states(RNG.normal(size=(60, 6)), RNG.uniform(size=12)),
    ),
]


@pytest.mark.parametrize(("name", "topic", "field", "make"), CASES, ids=[c[0] for c in CASES])
def test_the_client_reads_the_arrays_the_server_scored(
    tmp_path: Path, name: str, topic: str, field: str | None, make: Callable[[], bytes]
) -> None:
    data = make()
    ep = _decode(tmp_path, data, topic, field)
    _times, actions, _obs, _ = client_decode(
        tmp_path / "e.mcap", topic, "/none", action_field=field
    )
    np.testing.assert_array_equal(actions, ep.streams["action"].values)

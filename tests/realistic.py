"""Episode files shaped like real recorders' output: ROS 2 messages written by mcap_ros2 with the
message definitions `ros2 bag record` stores (dependencies appended), ROS 1 messages serialised
as rosbag does, and a teleop recorder's JSON with its own metadata records."""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

SEP = "=" * 80 + "\n"
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + SEP + TIME
VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
# A Pose and a Twist with what they depend on, as `ros2 bag record` appends them.
POSE = (
    "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n" + SEP + POINT + SEP + QUAT
)
TWIST = "MSG: geometry_msgs/Twist\nVector3  linear\nVector3  angular\n" + SEP + VECTOR3
# A trajectory point and the Duration it holds (JointTrajectory, a controller's state).
TRAJECTORY_POINT = (
    "MSG: trajectory_msgs/JointTrajectoryPoint\nfloat64[] positions\n"
    "float64[] velocities\nfloat64[] accelerations\nfloat64[] effort\n"
    "builtin_interfaces/Duration time_from_start\n"
    + SEP
    + "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n"
)

MSGDEFS: dict[str, str] = {
    "std_msgs/msg/Float64MultiArray": (
        "MultiArrayLayout  layout\nfloat64[]         data\n"
        + SEP
        + "MSG: std_msgs/MultiArrayLayout\nMultiArrayDimension[] dim\nuint32 data_offset\n"
        + SEP
        + "MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"
    ),
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n" + SEP + HEADER
    ),
    "geometry_msgs/msg/TwistStamped": "std_msgs/Header header\nTwist twist\n"
    + SEP
    + HEADER
    + SEP
    + TWIST,
    "geometry_msgs/msg/PoseStamped": "std_msgs/Header header\nPose pose\n"
    + SEP
    + HEADER
    + SEP
    + POSE,
    "geometry_msgs/msg/WrenchStamped": (
        "std_msgs/Header header\nWrench wrench\n"
        + SEP
        + HEADER
        + SEP
        + "MSG: geometry_msgs/Wrench\nVector3  force\nVector3  torque\n"
        + SEP
        + VECTOR3
    ),
    "sensor_msgs/msg/Joy": "std_msgs/Header header\nfloat32[] axes\nint32[] buttons\n"
    + SEP
    + HEADER,
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n" + SEP + HEADER + SEP + QUAT + SEP + VECTOR3
    ),
    "nav_msgs/msg/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
        + SEP
        + HEADER
        + SEP
        + "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n"
        + SEP
        + POSE
        + SEP
        + "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n"
        + SEP
        + TWIST
    ),
    "trajectory_msgs/msg/JointTrajectory": (
        "std_msgs/Header header\nstring[] joint_names\nJointTrajectoryPoint[] points\n"
        + SEP
        + HEADER
        + SEP
        + TRAJECTORY_POINT
    ),
    # ros2_control's joint_trajectory_controller state (`~/controller_state`), as ROS 2 Humble
    # defines it: the old `desired` and `actual` kept beside `reference` and `feedback`.
    "control_msgs/msg/JointTrajectoryControllerState": (
        "std_msgs/Header header\nstring[] joint_names\n"
        "trajectory_msgs/JointTrajectoryPoint reference\n"
        "trajectory_msgs/JointTrajectoryPoint feedback\n"
        "trajectory_msgs/JointTrajectoryPoint error\n"
        "trajectory_msgs/JointTrajectoryPoint output\n"
        "trajectory_msgs/JointTrajectoryPoint desired\n"
        "trajectory_msgs/JointTrajectoryPoint actual\n"
        "string[] multi_dof_joint_names\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_reference\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_feedback\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_error\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_output\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_desired\n"
        "trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_actual\n"
        + SEP
        + HEADER
        + SEP
        + TRAJECTORY_POINT
        + SEP
        + "MSG: trajectory_msgs/MultiDOFJointTrajectoryPoint\n"
        "geometry_msgs/Transform[] transforms\ngeometry_msgs/Twist[] velocities\n"
        "geometry_msgs/Twist[] accelerations\nbuiltin_interfaces/Duration time_from_start\n"
        + SEP
        + "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
        + SEP
        + VECTOR3
        + SEP
        + QUAT
        + SEP
        + TWIST
    ),
    # Camera messages as `ros2 bag record` stores their definitions.
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n"
    + SEP
    + HEADER,
    "sensor_msgs/msg/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + SEP + HEADER
    ),
    # What a teleop GUI or a success detector publishes labels as.
    "std_msgs/msg/String": "string data\n",
    "std_msgs/msg/Bool": "bool data\n",
}
JOINTS = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3", "gripper"]
T0 = 1_718_000_000 * 10**9  # a 2024 recording
DT = 20_000_000  # 50 Hz


def _stamp(i: int) -> dict[str, Any]:
    t = T0 + i * DT
    return {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "base_link"}


def _point(values: list[float], velocities: list[float]) -> dict[str, Any]:
    """A trajectory_msgs/JointTrajectoryPoint with positions and velocities only."""
    return {
        "positions": values,
        "velocities": velocities,
        "accelerations": [],
        "effort": [],
        "time_from_start": {"sec": 0, "nanosec": 0},
    }


def ros2_message(
    schema: str, row: np.ndarray, i: int, joints: Sequence[str] | None = None
) -> dict[str, Any]:
    """A message of a well-known type carrying `row` the way a real publisher fills it;
    `joints`: a JointState's names, in the order its values come (JOINTS by default)."""
    v = [float(x) for x in row]
    if schema == "std_msgs/msg/Float64MultiArray":
        dim = [{"label": "joints", "size": len(v), "stride": len(v)}]
        return {"layout": {"dim": dim, "data_offset": 0}, "data": v}
    if schema == "sensor_msgs/msg/JointState":
        n = len(v)
        return {
            "header": _stamp(i),
            "name": list(joints or JOINTS)[:n],
            "position": v,
            "velocity": [x * 0.5 for x in v],
            "effort": [0.0] * n,
        }
    if schema == "trajectory_msgs/msg/JointTrajectory":  # a controller's command: 1 point
        point = {
            "positions": v,
            "velocities": [x * 0.5 for x in v],
            "accelerations": [],
            "effort": [],
            "time_from_start": {"sec": 0, "nanosec": DT},
        }
        return {
            "header": _stamp(i),
            "joint_names": list(joints or JOINTS)[: len(v)],
            "points": [point],
        }
    if schema == "control_msgs/msg/JointTrajectoryControllerState":
        # The arm follows its setpoint 0.01 rad behind; `output` is empty as the position
        # interface leaves it, the multi-DOF fields are empty for an arm.
        reference = [x + 0.01 for x in v]
        empty: dict[str, Any] = {"transforms": [], "velocities": [], "accelerations": []}
        empty |= {"time_from_start": {"sec": 0, "nanosec": 0}}
        return {
            "header": _stamp(i),
            "joint_names": list(joints or JOINTS)[: len(v)],
            "reference": _point(reference, [0.0] * len(v)),
            "feedback": _point(v, [x * 0.5 for x in v]),
            "error": _point([r - x for r, x in zip(reference, v, strict=True)], [0.0] * len(v)),
            "output": _point([], []),
            "desired": _point(reference, [0.0] * len(v)),
            "actual": _point(v, [x * 0.5 for x in v]),
            "multi_dof_joint_names": [],
            **{f"multi_dof_{k}": empty for k in ("reference", "feedback", "error", "output")},
            **{f"multi_dof_{k}": empty for k in ("desired", "actual")},
        }
    if schema == "geometry_msgs/msg/TwistStamped":
        return {
            "header": _stamp(i),
            "twist": {
                "linear": dict(zip("xyz", v[:3], strict=True)),
                "angular": dict(zip("xyz", v[3:6], strict=True)),
            },
        }
    if schema == "geometry_msgs/msg/PoseStamped":
        return {
            "header": _stamp(i),
            "pose": {
                "position": dict(zip("xyz", v[:3], strict=True)),
                "orientation": dict(zip("xyzw", v[3:7], strict=True)),
            },
        }
    if schema == "geometry_msgs/msg/WrenchStamped":
        return {
            "header": _stamp(i),
            "wrench": {
                "force": dict(zip("xyz", v[:3], strict=True)),
                "torque": dict(zip("xyz", v[3:6], strict=True)),
            },
        }
    if schema == "sensor_msgs/msg/Imu":  # v: orientation xyzw, angular xyz, linear xyz
        cov = [0.01 * k for k in range(9)]  # constant, as drivers publish them
        return {
            "header": _stamp(i),
            "orientation": dict(zip("xyzw", v[:4], strict=True)),
            "orientation_covariance": cov,
            "angular_velocity": dict(zip("xyz", v[4:7], strict=True)),
            "angular_velocity_covariance": cov,
            "linear_acceleration": dict(zip("xyz", v[7:10], strict=True)),
            "linear_acceleration_covariance": cov,
        }
    if schema == "nav_msgs/msg/Odometry":  # v: position, orientation, linear, angular
        cov = [0.0] * 36
        return {
            "header": _stamp(i),
            "child_frame_id": "base_link",
            "pose": {
                "pose": {
                    "position": dict(zip("xyz", v[:3], strict=True)),
                    "orientation": dict(zip("xyzw", v[3:7], strict=True)),
                },
                "covariance": cov,
            },
            "twist": {
                "twist": {
                    "linear": dict(zip("xyz", v[7:10], strict=True)),
                    "angular": dict(zip("xyz", v[10:13], strict=True)),
                },
                "covariance": cov,
            },
        }
    if schema == "sensor_msgs/msg/Joy":
        axes = np.asarray(v, dtype=np.float32).astype(float).tolist()
        return {"header": _stamp(i), "axes": axes, "buttons": [1, 0]}
    raise ValueError(schema)


def ros2_episode(
    streams: Sequence[tuple[str, str, np.ndarray]],
    metadata: dict[str, str] | None = None,
    times: Callable[[int], int] | None = None,
    chunk_size: int = 1 << 20,
    joints: Sequence[str] | None = None,
    first: Mapping[str, int] | None = None,
) -> bytes:
    """streams: (topic, schema name, rows). Written with mcap_ros2's writer, as ros2 bag does
    (the Metadata record at the end, as rosbag2 writes its own on closing). `joints`: the
    JointState names in the order of each row's values; `first`: the step at which a topic's
    first message comes (0: the first step), as a topic the recorder discovered late."""
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size)
    schemas = {name: w.register_msgdef(name, MSGDEFS[name]) for _, name, _ in streams}
    starts = {topic: (first or {}).get(topic, 0) for topic, _, _ in streams}
    n = max(starts[topic] + len(rows) for topic, _, rows in streams)
    for i in range(n):
        t = times(i) if times else T0 + i * DT
        for topic, name, rows in streams:
            k = i - starts[topic]
            if 0 <= k < len(rows):
                w.write_message(
                    topic,
                    schemas[name],
                    ros2_message(name, rows[k], i, joints),
                    log_time=t,
                    publish_time=t,
                )
    if metadata is not None:
        w.add_metadata("episode", metadata)
    w.finish()
    return buf.getvalue()


ROS1_JOINT_STATE = (
    "Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    + SEP
    + "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
)


def _ros1_string(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def ros1_joint_state(row: np.ndarray, i: int) -> bytes:
    """rosbag's serialisation of sensor_msgs/JointState (little endian, length-prefixed)."""
    t = T0 + i * DT
    n = len(row)
    out = struct.pack("<III", i, t // 10**9, t % 10**9) + _ros1_string("base_link")
    out += struct.pack("<I", n) + b"".join(_ros1_string(j) for j in JOINTS[:n])
    for values in (row, row * 0.5, np.zeros(n)):
        out += struct.pack(f"<I{n}d", n, *values)
    return out


def ros1_episode(
    rows: np.ndarray, topic: str = "/joint_states", times: Callable[[int], int] | None = None
) -> bytes:
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros1", library="rosbag2mcap")
    sid = w.register_schema("sensor_msgs/JointState", "ros1msg", ROS1_JOINT_STATE.encode())
    cid = w.register_channel(topic, "ros1", sid)
    for i, row in enumerate(rows):
        t = times(i) if times else T0 + i * DT  # the header keeps the publisher's stamp
        w.add_message(cid, t, ros1_joint_state(row, i), t, sequence=i)
    w.finish()
    return buf.getvalue()


def shared_joint_states(
    arm: np.ndarray,
    gripper: np.ndarray,
    *,
    every: int = 5,
    reorder_every: int = 0,
    metadata: dict[str, str] | None = None,
    chunk_size: int = 1 << 20,
) -> bytes:
    """One `/joint_states` fed by two drivers, as on many real robots: the arm's driver at
    50 Hz (its joints, velocities and efforts) and the gripper's at a fifth of that, 1 ms
    later, with its one joint and empty velocity and effort. `reorder_every`: every so many
    arm messages list the joints in reverse (with their values), as a merging publisher may."""
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size)
    schema = w.register_msgdef("sensor_msgs/msg/JointState", MSGDEFS["sensor_msgs/msg/JointState"])
    names = JOINTS[: arm.shape[1]]
    for i, row in enumerate(arm):
        t = T0 + i * DT
        v = [float(x) for x in row]
        lists: dict[str, list[Any]] = {"name": names, "position": v}
        lists |= {"velocity": [x * 0.5 for x in v], "effort": [0.1] * len(v)}
        if reorder_every and i % reorder_every == reorder_every - 1:
            lists = {k: values[::-1] for k, values in lists.items()}
        msg: dict[str, Any] = {"header": _stamp(i), **lists}
        w.write_message("/joint_states", schema, msg, log_time=t, publish_time=t)
        if i % every == 0 and i // every < len(gripper):
            g = float(gripper[i // every])
            msg = {"header": _stamp(i), "name": ["finger_joint"], "position": [g]}
            msg |= {"velocity": [], "effort": []}
            w.write_message("/joint_states", schema, msg, log_time=t + 10**6, publish_time=t)
    if metadata is not None:
        w.add_metadata("episode", metadata)
    w.finish()
    return buf.getvalue()


def teleop_episode(
    actions: np.ndarray, *, success: str = "True", task: str = "fold the towel"
) -> bytes:
    """A teleop recorder's file: JSON actions with a timestamp object, and its own metadata
    records (recording_metadata, robot_model, final_metadata) instead of `episode`."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="teleop-recorder 2.3")
    schema = json.dumps(
        {
            "type": "object",
            "properties": {
                "timestamp": {
                    "type": "object",
                    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                },
                "data": {"type": "array", "items": {"type": "number"}},
            },
        }
    ).encode()
    sid = w.register_schema("teleop.ActionCommand", "jsonschema", schema)
    cid = w.register_channel("/action", "json", sid)
    w.add_metadata(
        "recording_metadata",
        {"task_name": task, "operator": "alice", "start_time": "2024-06-10T09:00:00Z"},
    )
    w.add_metadata("robot_model", {"name": "so100", "dof": str(actions.shape[1])})
    for i, row in enumerate(actions):
        t = T0 + i * DT
        payload = {
            "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
            "data": [float(x) for x in row],
        }
        w.add_message(cid, t, json.dumps(payload).encode(), t, sequence=i)
    w.add_metadata("final_metadata", {"success": success, "duration_s": "12.0"})
    w.finish()
    return buf.getvalue()


# rosbag2's QoS string for a reliable, volatile topic, as `ros2 bag record` keeps it.
ROSBAG2_QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: "
    "9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)


def rosbag2_bag(
    folder: Path,
    streams: Sequence[tuple[str, str, np.ndarray]],
    *,
    split_every: int | None = None,
    custom_data: Mapping[str, str] | None = None,
    compress_file: bool = False,
    write_metadata: bool = True,
    distro: str = "jazzy",
) -> list[Path]:
    """A bag folder as `ros2 bag record -s mcap -o folder [--max-bag-duration ...]` leaves it:
    `<name>_0.mcap`, `<name>_1.mcap`, ... (a new file every `split_every` steps), each with
    its own schemas and channels (QoS and type hash in the channel metadata), chunks neither
    compressed nor CRC'd (the plugin's defaults) and the plugin's `rosbag2` record (only
    ROS_DISTRO); then metadata.yaml (version 9, as yaml-cpp writes it) listing the files and
    holding `--custom-data`. `compress_file`: `--compression-mode file --compression-format
    zstd` (each closed file a zstd stream, `.mcap.zstd`). Returns the files."""
    from mcap.writer import CompressionType, Writer
    from mcap_ros2._dynamic import serialize_dynamic

    folder.mkdir(parents=True, exist_ok=True)
    n = max(len(rows) for _, _, rows in streams)
    every = split_every or n
    encoders = {name: serialize_dynamic(name, MSGDEFS[name])[name] for _, name, _ in streams}
    files: list[Path] = []
    counts: dict[str, int] = {topic: 0 for topic, _, _ in streams}
    entries = []
    for start in range(0, n, every):
        path = folder / f"{folder.name}_{len(files)}.mcap"
        with open(path, "wb") as f:
            w = Writer(
                f, chunk_size=768 * 1024, compression=CompressionType.NONE, enable_crcs=False
            )
            w.start(profile="ros2", library="libmcap 1.4.0")
            channels = {}
            for topic, name, _ in streams:
                sid = w.register_schema(name, "ros2msg", MSGDEFS[name].encode())
                meta = {
                    "offered_qos_profiles": ROSBAG2_QOS,
                    "topic_type_hash": "RIHS01_" + "ab" * 32,
                }
                channels[topic] = w.register_channel(topic, "cdr", sid, meta)
            written = 0
            for i in range(start, min(start + every, n)):
                t = T0 + i * DT
                for topic, name, rows in streams:
                    if i < len(rows):
                        data = encoders[name](ros2_message(name, rows[i], i, None))
                        w.add_message(channels[topic], t, data, t)
                        counts[topic] += 1
                        written += 1
            w.add_metadata("rosbag2", {"ROS_DISTRO": distro})
            w.finish()
        end = min(start + every, n) - 1
        if compress_file:
            import zstandard

            packed = path.with_name(path.name + ".zstd")
            packed.write_bytes(zstandard.ZstdCompressor().compress(path.read_bytes()))
            path.unlink()
            path = packed
        files.append(path)
        entries.append((path.name, T0 + start * DT, (end - start) * DT, written))
    if write_metadata:
        (folder / "metadata.yaml").write_text(
            _bag_metadata(streams, counts, entries, custom_data or {}, compress_file, distro)
        )
    return files


def _bag_metadata(
    streams: Sequence[tuple[str, str, np.ndarray]],
    counts: Mapping[str, int],
    entries: Sequence[tuple[str, int, int, int]],
    custom: Mapping[str, str],
    compressed: bool,
    distro: str,
) -> str:
    """metadata.yaml in the layout yaml-cpp gives it (block style, `~` for an empty map)."""
    start, end = entries[0][1], entries[-1][1] + entries[-1][2]
    out = [
        "rosbag2_bagfile_information:",
        "  version: 9",
        "  storage_identifier: mcap",
        "  duration:",
        f"    nanoseconds: {end - start}",
        "  starting_time:",
        f"    nanoseconds_since_epoch: {start}",
        f"  message_count: {sum(counts.values())}",
        "  topics_with_message_count:",
    ]
    qos = ROSBAG2_QOS.replace("\n", "\\n")
    for topic, name, _ in streams:
        out += [
            "    - topic_metadata:",
            f"        name: {topic}",
            f"        type: {name}",
            "        serialization_format: cdr",
            f'        offered_qos_profiles: "{qos}"',
            f"        type_description_hash: RIHS01_{'ab' * 32}",
            f"      message_count: {counts[topic]}",
        ]
    empty = '""'
    out += [
        f"  compression_format: {'zstd' if compressed else empty}",
        f"  compression_mode: {'FILE' if compressed else empty}",
        "  relative_file_paths:",
        *[f"    - {name}" for name, *_ in entries],
        "  files:",
    ]
    for name, t0, dur, count in entries:
        out += [
            f"    - path: {name}",
            "      starting_time:",
            f"        nanoseconds_since_epoch: {t0}",
            "      duration:",
            f"        nanoseconds: {dur}",
            f"      message_count: {count}",
        ]
    if custom:
        out += ["  custom_data:", *[f"    {k}: {v}" for k, v in custom.items()]]
    else:
        out.append("  custom_data: ~")
    out.append(f"  ros_distro: {distro}")
    return "\n".join(out) + "\n"

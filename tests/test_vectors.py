"""The flattening rules on every kind of decoded object the decoders hand over: JSON dicts,
ROS dynamic classes (slots), protobuf messages and their repeated fields, numpy arrays."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from winnow_client.vectors import explain, fields_of, is_clock, vector


class Time:
    __slots__ = ("sec", "nanosec")  # noqa: RUF023 (schema order is the point)

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec, self.nanosec = sec, nanosec


class Header:
    __slots__ = ("stamp", "frame_id")  # noqa: RUF023 (schema order is the point)

    def __init__(self) -> None:
        self.stamp, self.frame_id = Time(3, 4), "base"


class Command:
    """A ROS 2 message as mcap_ros2 builds it: slots in schema order, a private one."""

    __slots__ = ("header", "joints", "gripper", "enabled", "mode", "_type")  # noqa: RUF023 (schema order is the point)

    def __init__(self) -> None:
        self.header = Header()
        self.joints = np.array([0.5, -1.0, 2.0])
        self.gripper = [Time(1, 2), 0.25]  # a time inside a list: its fields skipped by name
        self.enabled = True
        self.mode = "position"
        self._type = "x"


def test_every_kind_of_value_flattens_by_the_same_rules() -> None:
    msg = Command()
    w = explain(msg)
    assert w.values == [0.5, -1.0, 2.0, 0.25, 1.0]
    assert w.names == ["joints[0]", "joints[1]", "joints[2]", "gripper[1]", "enabled"]
    assert w.skipped == ["header", "gripper[0].sec", "gripper[0].nanosec"]
    # The same object as a JSON writer would send it.
    as_json: dict[str, Any] = {
        "timestamp": 17,
        "joints": [0.5, -1.0, 2.0],
        "gripper": [{"sec": 1, "nanosec": 2}, 0.25],
        "enabled": True,
        "mode": "position",
        "missing": None,
    }
    values = vector(as_json)
    assert values[:5] == [0.5, -1.0, 2.0, 0.25, 1.0] and math.isnan(values[5])
    # Asked again (the kinds are remembered per type), the answers are the same.
    assert explain(msg).values == w.values and vector(as_json)[:5] == values[:5]


def test_protobuf_messages_and_repeated_fields(tmp_path: Any) -> None:
    from google.protobuf import timestamp_pb2

    from service.mcapio.write import _proto_class

    vec = _proto_class()(data=[1.5, 2, -3])
    assert vector(vec) == [1.5, 2.0, -3.0]
    assert explain(vec).names == ["data[0]", "data[1]", "data[2]"]
    stamp = timestamp_pb2.Timestamp(seconds=5, nanos=6)
    assert fields_of(stamp) == [("seconds", 5), ("nanos", 6)]
    assert is_clock("when", stamp) and not is_clock("data", vec.data)
    assert fields_of(vec.data) is None and fields_of(3.0) is None


def test_numpy_numbers_are_numbers() -> None:
    """A decoder that hands numpy scalars (or arrays of them) loses no dimension: before,
    an int64 or a float32 was skipped like a string."""
    got = vector({"a": np.float64(2.5), "b": np.int64(3), "c": [np.float32(1.5), np.bool_(True)]})
    assert got == [2.5, 3.0, 1.5, 1.0]
    assert vector({"j": np.arange(3, dtype=np.int32)}) == [0.0, 1.0, 2.0]
    assert vector({"t": (1, 2.5), "n": [[1, 2], [3]]}) == [1.0, 2.5, 1.0, 2.0, 3.0]

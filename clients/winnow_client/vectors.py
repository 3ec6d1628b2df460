"""How one decoded message becomes a float vector: the rules the Winnow server scores with and
this client hands to trainers. Both import this module, so they cannot drift apart.

The message is whatever a decoder produced: a dict (JSON), a ROS 1 / ROS 2 dynamic class, or
a protobuf message. In order:

1. **A field selector** (`position`, `pose.position`, `axes`) takes that field only.
2. **Well-known types**, by schema name (ROS 1 and ROS 2 spellings alike), take what a user
   means: a `*MultiArray` is its `data` (its layout is never a dimension); `JointState` its
   `position` (`velocity` and `effort` by selector), named by the joint names (a topic whose
   messages name different joints is read by name: `winnow_client.joints`); a
   `JointTrajectory` its first point's `positions`, and a trajectory controller's state
   (`control_msgs/JointTrajectoryControllerState`) the joints as measured, `feedback.positions`
   (`actual.positions` in messages from before ROS 2 Humble), both named by `joint_names`; `Twist`,
   `TwistStamped` linear and angular; `Pose`, `PoseStamped` position and orientation;
   `Wrench`, `WrenchStamped` force and torque; `Joy` its axes (`buttons` by selector);
   `Imu` orientation, angular velocity and linear acceleration, `Odometry` pose and twist,
   and the `*WithCovariance(Stamped)` forms their pose or twist — covariances are never
   dimensions.
3. **Everything else** flattens every numeric field in schema order, skipping clocks at any
   depth: fields named like a stamp (`header`, `stamp`, `timestamp`, `seq`, …) and any
   structure that is a seconds/nanoseconds pair. A clock is never a dimension.

Booleans count as 0/1 (a gripper command is an action), a JSON null as NaN (the NaN check
flags it and the width holds), strings and byte blobs are skipped. Every dimension has a name
(`position.x`, a joint name, `data[3]`), kept end to end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt

# Field names that hold a clock or a counter, never a signal (compared case-insensitively).
CLOCK_FIELDS = frozenset(
    {
        "header",
        "stamp",
        "timestamp",
        "time_stamp",
        "timestamp_ns",
        "timestamp_us",
        "timestamp_ms",
        "stamp_ns",
        "time",
        "time_ns",
        "log_time",
        "publish_time",
        "sec",
        "secs",
        "nsec",
        "nsecs",
        "nanosec",
        "nanosecs",
        "seconds",
        "nanos",
        "seq",
        "sequence",
        "sequence_number",
        "frame_id",
    }
)
# Structures made of these keys only are a time value (ROS Time/Duration, protobuf Timestamp).
_CLOCK_PARTS = frozenset(
    {"sec", "secs", "nsec", "nsecs", "nanosec", "nanosecs", "seconds", "nanos"}
)


@dataclass(frozen=True)
class Default:
    """A well-known type's default: (selector, name prefix) parts, and where names come from."""

    parts: tuple[tuple[str, str], ...]
    names_from: str | None = None  # a parallel list of names (JointState.name)
    selectable: tuple[str, ...] = ()  # other fields a user may select, named the same way
    # The parts under an older spelling of the type, used where the message lacks the first
    # part's field (a message from before a ROS release renamed it).
    older: tuple[tuple[str, str], ...] = ()


_JOINTS = ("position", "velocity", "effort")
# A trajectory controller's command (ros2_control's JointTrajectoryController, teleop bridges):
# its first point is the setpoint the arm is sent to next; later points (a planner's whole
# plan in one message) are not steps of the episode.
_POINT = "points.0."
_SETPOINT = tuple(_POINT + f for f in ("positions", "velocities", "accelerations", "effort"))
# A trajectory controller's state (ros2_control's `~/controller_state`, ROS 1's `~/state`): the
# joints as measured, which is what an episode's state is; the setpoint, the error and the
# controller's output are other fields a user may select. ROS 2 Humble renamed `actual` to
# `feedback` and `desired` to `reference` (keeping the old ones until Jazzy dropped them).
_POINT_FIELDS = ("positions", "velocities", "accelerations", "effort")
_CONTROLLER_STATE = tuple(
    f"{point}.{f}"
    for point in ("feedback", "reference", "error", "output", "actual", "desired")
    for f in _POINT_FIELDS
)
WELL_KNOWN: dict[str, Default] = {
    "sensor_msgs/JointState": Default((("position", ""),), "name", _JOINTS),
    "trajectory_msgs/JointTrajectory": Default(((_SETPOINT[0], ""),), "joint_names", _SETPOINT[1:]),
    "control_msgs/JointTrajectoryControllerState": Default(
        (("feedback.positions", ""),),
        "joint_names",
        _CONTROLLER_STATE[1:],
        older=(("actual.positions", ""),),
    ),
    "sensor_msgs/Joy": Default((("axes", "axes"),)),
    "geometry_msgs/Twist": Default((("linear", "linear"), ("angular", "angular"))),
    "geometry_msgs/TwistStamped": Default(
        (("twist.linear", "linear"), ("twist.angular", "angular"))
    ),
    "geometry_msgs/Pose": Default((("position", "position"), ("orientation", "orientation"))),
    "geometry_msgs/PoseStamped": Default(
        (("pose.position", "position"), ("pose.orientation", "orientation"))
    ),
    "geometry_msgs/Wrench": Default((("force", "force"), ("torque", "torque"))),
    "geometry_msgs/WrenchStamped": Default(
        (("wrench.force", "force"), ("wrench.torque", "torque"))
    ),
    # Covariances are a driver's constant guesses, not signals: never dimensions.
    "sensor_msgs/Imu": Default(
        (
            ("orientation", "orientation"),
            ("angular_velocity", "angular_velocity"),
            ("linear_acceleration", "linear_acceleration"),
        )
    ),
    "nav_msgs/Odometry": Default(
        (
            ("pose.pose.position", "position"),
            ("pose.pose.orientation", "orientation"),
            ("twist.twist.linear", "linear"),
            ("twist.twist.angular", "angular"),
        )
    ),
    "geometry_msgs/PoseWithCovariance": Default(
        (("pose.position", "position"), ("pose.orientation", "orientation"))
    ),
    "geometry_msgs/PoseWithCovarianceStamped": Default(
        (("pose.pose.position", "position"), ("pose.pose.orientation", "orientation"))
    ),
    "geometry_msgs/TwistWithCovariance": Default(
        (("twist.linear", "linear"), ("twist.angular", "angular"))
    ),
    "geometry_msgs/TwistWithCovarianceStamped": Default(
        (("twist.twist.linear", "linear"), ("twist.twist.angular", "angular"))
    ),
}
_MULTIARRAY = Default((("data", "data"),))


def type_key(schema_name: str) -> str:
    """`sensor_msgs/msg/JointState` and `sensor_msgs/JointState` name the same type."""
    return schema_name.replace("/msg/", "/")


def default_for(schema_name: str) -> Default | None:
    key = type_key(schema_name)
    if key.startswith("std_msgs/") and key.endswith("MultiArray"):
        return _MULTIARRAY
    return WELL_KNOWN.get(key)


def describe_rule(schema_name: str, selector: str | None) -> str:
    """In words, which rule turns this schema's messages into vectors."""
    d = default_for(schema_name)
    if selector:
        return f"field {selector!r}"
    if d is not None:
        rule = f"{type_key(schema_name)}: " + ", ".join(p for p, _ in d.parts)
        if d.older:
            rule += " (" + ", ".join(p for p, _ in d.older) + " in older messages)"
        return rule
    return "every numeric field, clocks skipped"


# What a value is, decided once per type: the same message classes come by the thousand, and
# the checks (abstract base classes, attribute probes) cost more than the walk itself.
_NUMBER, _BOOL, _NONE, _TEXT, _SEQUENCE, _MAPPING, _FIELDS, _OTHER = range(8)


_KINDS: dict[type, tuple[int, tuple[str, ...]]] = {}
_KINDS_MAX = 4096  # decoders make classes per schema: a long-lived worker sees many


def _kind(cls: type) -> tuple[int, tuple[str, ...]]:
    """(kind, field names in schema order for _FIELDS)."""
    known = _KINDS.get(cls)
    if known is None:
        if len(_KINDS) >= _KINDS_MAX:
            _KINDS.clear()
        known = _KINDS[cls] = _classify(cls)
    return known


def _classify(cls: type) -> tuple[int, tuple[str, ...]]:
    if issubclass(cls, bool | np.bool_):
        return _BOOL, ()
    if issubclass(cls, int | float | np.integer | np.floating):
        return _NUMBER, ()
    if cls is type(None):
        return _NONE, ()
    if issubclass(cls, str | bytes | bytearray | memoryview):
        return _TEXT, ()
    if issubclass(cls, Mapping):
        return _MAPPING, ()
    if issubclass(cls, list | tuple):
        return _SEQUENCE, ()
    descriptor = getattr(cls, "DESCRIPTOR", None)
    if descriptor is not None and hasattr(descriptor, "fields"):  # protobuf message
        return _FIELDS, tuple(f.name for f in descriptor.fields)
    slots = getattr(cls, "__slots__", None) or ()
    if isinstance(slots, str):
        slots = (slots,)
    names = tuple(name for name in slots if not name.startswith("_"))
    if names:  # ROS 1 (genpy) and ROS 2 (mcap_ros2) dynamic classes
        return _FIELDS, names
    # protobuf repeated fields and numpy arrays: sized and iterable.
    if hasattr(cls, "__len__") and (hasattr(cls, "__iter__") or hasattr(cls, "__getitem__")):
        return _SEQUENCE, ()
    return _OTHER, ()


def fields_of(obj: Any) -> list[tuple[str, Any]] | None:
    """(name, value) of a structured message in schema order; None for anything else."""
    kind, names = _kind(type(obj))
    if kind == _MAPPING:
        return list(obj.items())
    if kind == _FIELDS:
        return [(name, getattr(obj, name)) for name in names]
    return None


def _is_sequence(obj: Any) -> bool:
    return _kind(type(obj))[0] == _SEQUENCE


def is_clock(name: str, value: Any) -> bool:
    """A field that holds a clock or a counter: by its name, or by being a time structure."""
    if name.lower() in CLOCK_FIELDS:
        return True
    kind, names = _kind(type(value))
    if kind == _FIELDS:
        return _time_fields(names)
    if kind == _MAPPING:
        return bool(value) and {str(n).lower() for n in value} <= _CLOCK_PARTS
    return False


@lru_cache(maxsize=4096)
def _time_fields(names: tuple[str, ...]) -> bool:
    return bool(names) and {n.lower() for n in names} <= _CLOCK_PARTS


_SECONDS = ("sec", "secs", "seconds")
_NANOS = ("nanosec", "nsec", "nsecs", "nanos", "nanosecs")


def time_parts(obj: Any) -> list[float]:
    """[seconds, nanoseconds] of a time structure: ROS 2 `builtin_interfaces/Time` (sec,
    nanosec), ROS 1 `time` (secs, nsecs), protobuf `Timestamp` (seconds, nanos), or a JSON
    object of those keys. KeyError naming what the value holds, where it is none of them."""
    parts = dict(fields_of(obj) or [])
    sec = next((parts[k] for k in _SECONDS if k in parts), None)
    nsec = next((parts[k] for k in _NANOS if k in parts), None)
    if isinstance(sec, bool) or not isinstance(sec, int | float):
        have = ", ".join(parts) if parts else type(obj).__name__
        raise KeyError(f"not a time (seconds and nanoseconds); it holds {have}")
    if isinstance(nsec, bool) or not isinstance(nsec, int | float | None):
        raise KeyError("not a time: its nanoseconds are not a number")
    return [float(sec), float(nsec or 0)]


def time_ns(obj: Any) -> int:
    sec, nsec = time_parts(obj)
    return int(sec) * 1_000_000_000 + int(nsec)


@dataclass
class Walk:
    """What one flattening found: values, and (when asked) names and skipped clock fields."""

    values: list[float] = field(default_factory=list)
    names: list[str] | None = None
    skipped: list[str] | None = None


_PLAIN = frozenset({float, int, np.float64})  # float() of each is its value


def _walk(obj: Any, path: str, w: Walk) -> None:
    kind, names = _kind(type(obj))
    if kind == _NUMBER:
        w.values.append(float(obj))
    elif kind == _BOOL:
        w.values.append(1.0 if obj else 0.0)
    elif kind == _NONE:
        w.values.append(math.nan)
    elif kind == _SEQUENCE:
        items = list(obj)
        if set(map(type, items)) <= _PLAIN:  # the common case, flat
            w.values.extend(map(float, items))
            if w.names is not None:
                w.names.extend(f"{path}[{i}]" for i in range(len(items)))
            return
        for i, item in enumerate(items):
            _walk(item, f"{path}[{i}]" if w.names is not None else path, w)
        return
    elif kind in (_MAPPING, _FIELDS):
        parts = obj.items() if kind == _MAPPING else ((n, getattr(obj, n)) for n in names)
        for name, value in parts:
            sub = f"{path}.{name}" if path else name
            if is_clock(name, value):
                if w.skipped is not None and not isinstance(value, str):
                    w.skipped.append(sub)
                continue
            _walk(value, sub, w)
        return
    else:  # text, bytes, and what is neither a number nor a structure
        return
    if w.names is not None:
        w.names.append(path)


def select(obj: Any, path: str) -> Any:
    """The value at a dotted path (`pose.position`, `data.3`); KeyError names what exists."""
    for part in path.split("."):
        if isinstance(obj, Mapping):
            if part not in obj:
                raise KeyError(f"no field {part!r} (have: {', '.join(map(str, obj))})")
            obj = obj[part]
        elif part.isdigit() and _is_sequence(obj):
            obj = obj[int(part)]
        else:
            if not hasattr(obj, part):
                names = [n for n, _ in (fields_of(obj) or [])]
                raise KeyError(f"no field {part!r} (have: {', '.join(names)})")
            obj = getattr(obj, part)
    return obj


def _parts(schema_name: str, selector: str | None) -> tuple[list[tuple[str, str]], Default | None]:
    d = default_for(schema_name)
    if selector:
        return [(selector, selector)], d
    if d is not None:
        return list(d.parts), d
    return [("", "")], None


def _flatten(message: Any, schema_name: str, selector: str | None, w: Walk) -> None:
    parts, d = _parts(schema_name, selector)
    if not selector and d is not None and d.older and not _has(message, parts[0][0]):
        parts = list(d.older)
    for sel, prefix in parts:
        _walk(select(message, sel) if sel else message, prefix, w)


def _has(message: Any, path: str) -> bool:
    try:
        select(message, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


def vector(message: Any, schema_name: str = "", selector: str | None = None) -> list[float]:
    """The message's float vector under the rules above."""
    w = Walk()
    _flatten(message, schema_name, selector, w)
    return w.values


def explain(message: Any, schema_name: str = "", selector: str | None = None) -> Walk:
    """The vector with each dimension's name and the clock fields left out."""
    w = Walk(names=[], skipped=[])
    _flatten(message, schema_name, selector, w)
    assert w.names is not None
    d = default_for(schema_name)
    sel = selector or (d.parts[0][0] if d is not None and len(d.parts) == 1 else None)
    if d is not None and d.names_from and sel in (d.parts[0][0], *d.selectable):
        # JointState: dimensions are named by the joints when the lists line up.
        try:
            labels = [str(x) for x in select(message, d.names_from)]
        except (KeyError, TypeError):
            labels = []
        if len(labels) == len(w.values) and all(labels):
            w.names = labels
    w.names = [n or f"[{i}]" for i, n in enumerate(w.names)]
    return w


# Epoch clocks in seconds, milliseconds, microseconds and nanoseconds: 2001-09-09 .. 2100.
_EPOCH_RANGES = tuple((1e9 * k, 4.1e9 * k) for k in (1.0, 1e3, 1e6, 1e9))


def suspicious_dims(names: Sequence[str], values: npt.NDArray[np.float64]) -> list[str]:
    """Notes on dimensions of a (steps, dims) stream that look like a clock or a counter
    although their names do not say so: they stay dimensions (it is ambiguous), but the
    episode says which. Vectorised over dimensions: it runs on every decoded stream."""
    if values.ndim != 2 or values.shape[0] < 3 or values.shape[1] == 0:
        return []
    with np.errstate(all="ignore"):
        # Only a dimension whose first value lies in an epoch range, or whose first step is
        # one, can be either; the full checks below run on those few (usually none).
        first, step = values[0], values[1] - values[0]
        maybe = step == 1
        for a, b in _EPOCH_RANGES:
            maybe |= (first >= a) & (first <= b)
        dims = np.flatnonzero(maybe)
        if dims.size == 0:
            return []
        picked = values[:, dims]
        finite = np.isfinite(picked).all(axis=0)
        lo, hi = picked.min(axis=0), picked.max(axis=0)
        clock = np.zeros(dims.size, dtype=bool)
        for a, b in _EPOCH_RANGES:
            clock |= (lo >= a) & (hi <= b)
        counter = (np.diff(picked, axis=0) == 1).all(axis=0) & (picked == np.round(picked)).all(
            axis=0
        )
    notes: list[str] = []
    for j in np.flatnonzero(finite & (clock | counter)).tolist():
        k = int(dims[j])
        name = names[k] if k < len(names) else f"[{k}]"
        if clock[j]:
            notes.append(f"{name} looks like a clock (≈ {lo[j]:.4g}); select a field to skip it")
        else:
            notes.append(f"{name} counts up by one each message (a sequence counter?)")
    return notes

"""Turn one decoded message (dict, ROS object, protobuf message) into a flat list of floats.

With a field selector (`position`, `pose.position`), only that field is taken; otherwise every
numeric field is taken in schema order, skipping a top-level `header` (ROS stamps and frame
ids are not part of the signal). Booleans count as 0/1 (a gripper command is an action);
strings and byte blobs are skipped.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

SKIP_TOP_LEVEL = frozenset({"header"})


def _fields(obj: Any) -> list[tuple[str, Any]] | None:
    if isinstance(obj, Mapping):
        return list(obj.items())
    descriptor = getattr(obj, "DESCRIPTOR", None)
    if descriptor is not None and hasattr(descriptor, "fields"):  # protobuf message
        return [(f.name, getattr(obj, f.name)) for f in descriptor.fields]
    slots = getattr(type(obj), "__slots__", None) or ()
    names = [name for name in slots if not name.startswith("_")]
    if names:  # ROS 1 (genpy) and ROS 2 (mcap_ros2) dynamic classes
        return [(name, getattr(obj, name)) for name in names]
    return None


def _is_sequence(obj: Any) -> bool:
    if isinstance(obj, list | tuple):
        return True
    # protobuf repeated fields and numpy arrays: sized, indexable, and not a message.
    return (
        hasattr(obj, "__len__")
        and (hasattr(obj, "__iter__") or hasattr(obj, "__getitem__"))
        and not isinstance(obj, Mapping)
        and _fields(obj) is None
    )


def _flatten(obj: Any, out: list[float], top: bool) -> None:
    if isinstance(obj, bool):
        out.append(1.0 if obj else 0.0)
    elif isinstance(obj, int | float):
        out.append(float(obj))
    elif obj is None:
        # JSON null in a numeric field is a missing value: NaN keeps the vector's width and
        # lets the NaN check flag it.
        out.append(float("nan"))
    elif isinstance(obj, str | bytes | bytearray | memoryview):
        return
    elif _is_sequence(obj):
        for item in obj:
            _flatten(item, out, False)
    else:
        fields = _fields(obj)
        if fields is None:
            return
        for name, value in fields:
            if top and name in SKIP_TOP_LEVEL:
                continue
            _flatten(value, out, False)


def select(obj: Any, path: str) -> Any:
    for part in path.split("."):
        if isinstance(obj, Mapping):
            if part not in obj:
                raise KeyError(f"no field {part!r} (have: {', '.join(map(str, obj))})")
            obj = obj[part]
        elif isinstance(obj, list | tuple) and part.isdigit():
            obj = obj[int(part)]
        else:
            if not hasattr(obj, part):
                names = [n for n, _ in (_fields(obj) or [])]
                raise KeyError(f"no field {part!r} (have: {', '.join(names)})")
            obj = getattr(obj, part)
    return obj


def to_floats(obj: Any, field: str | None) -> list[float]:
    out: list[float] = []
    if field:
        _flatten(select(obj, field), out, False)
    else:
        _flatten(obj, out, True)
    return out

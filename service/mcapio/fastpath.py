"""Fast paths that decode a whole channel at once, verified against the generic decoder.

The generic decoders (mcap-*-support) build one Python object per message, which is where the
time goes. Two shortcuts, each tried first and each falling back to the generic path:

- **fixed layout** (ROS 1, ROS 2 CDR, protobuf): when every message on a channel has the same
  byte length, each value sits at the same offset in every message. The offsets are found once
  by matching a few generically decoded messages against the raw bytes; then all messages are
  read as one numpy view. Another sample is decoded generically and must agree exactly.
- **JSON**: all payloads are parsed by one `json.loads` call, and a plan of key paths, taken
  from the first message, extracts the numeric leaves column by column; a sample is checked
  against the generic flattening.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from service.mcapio.values import is_clock, select

F64 = npt.NDArray[np.float64]
Row = Callable[[bytes], list[float]]

_SAMPLE = 8  # messages decoded generically to find, and again to verify, the layout
_LAYOUTS = (("<f8", 8), ("<f4", 4))


def _sample(n: int, k: int, seed: int) -> npt.NDArray[np.int64]:
    if n <= k:
        return np.arange(n)
    spread = np.linspace(0, n - 1, k // 2).round().astype(np.int64)
    rand = np.random.default_rng(seed).choice(n, k - spread.size, replace=False)
    return np.unique(np.concatenate([spread, rand]))


def _agrees(values: F64, rows: Sequence[list[float]], idx: npt.NDArray[np.int64]) -> bool:
    expected = np.asarray(rows, dtype=np.float64)
    return expected.shape == values[idx].shape and bool(
        np.array_equal(values[idx], expected, equal_nan=True)
    )


def fixed_layout(raw: npt.NDArray[np.uint8], row: Row) -> F64 | None:
    """`raw` holds every payload of the channel as one (n, width) byte matrix."""
    # Arbitrary bytes read as floats are often NaN or out of range: expected, not an error.
    with np.errstate(all="ignore"):
        return _fixed_layout(raw, row)


def _fixed_layout(raw: npt.NDArray[np.uint8], row: Row) -> F64 | None:
    n, width = raw.shape
    if n < 2:
        return None
    probe = _sample(n, _SAMPLE, seed=1)
    rows = [row(raw[i].tobytes()) for i in probe]
    d = len(rows[0])
    if d == 0 or any(len(r) != d for r in rows):
        return None
    sample = raw[probe]
    target = np.asarray(rows, dtype=np.float64)  # (s, d)
    windows = {
        dt: np.ascontiguousarray(np.lib.stride_tricks.sliding_window_view(sample, size, axis=1))
        .view(dt)[..., 0]
        .astype(np.float64)
        for dt, size in _LAYOUTS
        if width >= size
    }
    layout: list[tuple[int, str, int]] = []
    next_free = 0
    for k in range(d):
        want = target[:, k : k + 1]
        found = None
        for dt, size in _LAYOUTS:
            win = windows.get(dt)
            if win is None:
                continue
            match = (win == want) | (np.isnan(win) & np.isnan(want))
            cands = np.flatnonzero(match.all(axis=0))
            cands = cands[cands >= next_free]  # schema order: fields do not overlap
            if cands.size:
                found = (int(cands[0]), dt, size)
                break
        if found is None:
            return None
        layout.append(found)
        next_free = found[0] + found[2]
    values = np.empty((n, d), dtype=np.float64)
    for k, (offset, dt, size) in enumerate(layout):
        values[:, k] = np.ascontiguousarray(raw[:, offset : offset + size]).view(dt)[:, 0]
    check = _sample(n, _SAMPLE, seed=2)
    return values if _agrees(values, [row(raw[i].tobytes()) for i in check], check) else None


Path = tuple[Any, ...]


def _plan(obj: Any, path: Path, out: list[tuple[Path, bool]]) -> bool:
    """Key paths to numeric leaves (is_list marks a list of numbers); False: no plan."""
    if obj is None or isinstance(obj, bool | int | float):
        out.append((path, False))
        return True
    if isinstance(obj, str):
        return True
    if isinstance(obj, list):
        if all(v is None or isinstance(v, bool | int | float) for v in obj):
            out.append((path, True))
            return True
        return False  # lists of objects: leave it to the generic path
    if isinstance(obj, dict):
        for key, value in obj.items():
            if is_clock(key, value):  # the shared rules: a clock is never a dimension
                continue
            if not _plan(value, (*path, key), out):
                return False
        return True
    return False


def _get(obj: Any, path: Path) -> Any:
    for key in path:
        obj = obj[key]
    return obj


def json_channel(payloads: Sequence[bytes], selector: str | None, row: Row) -> F64 | None:
    n = len(payloads)
    if n == 0:
        return None
    try:
        messages = json.loads(b"[" + b",".join(payloads) + b"]")
    except ValueError:
        return None  # one bad message: the generic path names it
    if selector:
        try:
            messages = [select(m, selector) for m in messages]
        except (KeyError, IndexError, TypeError):
            return None
    plan: list[tuple[Path, bool]] = []
    if not _plan(messages[0], (), plan) or not plan:
        return None
    try:
        columns = []
        for path, is_list in plan:
            col = np.array([_get(m, path) for m in messages], dtype=np.float64)
            columns.append(col if is_list else col[:, None])
            if col.ndim != (2 if is_list else 1):
                return None
        values = np.concatenate(columns, axis=1) if len(columns) > 1 else columns[0]
    except (KeyError, IndexError, TypeError, ValueError):
        return None  # ragged or differently shaped messages
    check = _sample(n, _SAMPLE, seed=3)
    return values if _agrees(values, [row(payloads[i]) for i in check], check) else None

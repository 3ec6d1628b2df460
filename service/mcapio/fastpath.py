"""Fast paths that decode a whole channel at once, verified against the generic decoder.

The generic decoders (mcap-*-support) build one Python object per message, which is where the
time goes. Two shortcuts, each tried first and each falling back to the generic path:

- **fixed layout** (ROS 1, ROS 2 CDR, protobuf): when every message on a channel has the same
  byte length, each value sits at the same offset in every message. The offsets are found once
  by matching a few generically decoded messages against the raw bytes; then all messages are
  read as one numpy view. Another sample is decoded generically and must agree exactly.
- **JSON**: all payloads are parsed by one `orjson.loads` call (`json.loads` where orjson refuses
  the text), and a plan of key paths, taken from the first message, extracts the numeric
  leaves column by column; a sample is checked against the generic flattening (the standard
  library's `json`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Hashable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np
import numpy.typing as npt
import orjson

from service.mcapio.values import is_clock, select

F64 = npt.NDArray[np.float64]
Row = Callable[[bytes], list[float]]

_SAMPLE = 8  # messages decoded generically to find, and again to verify, the layout
# A layout a worker found before for the same schema, selector and width is verified on
# fewer: the first, the last and two more (a generic decode costs ~10 µs a message).
_KNOWN_CHECK = 4
_LAYOUTS = (("<f8", 8), ("<f4", 4))
# A time's seconds and nanoseconds: ROS 2 int32 + uint32, ROS 1 uint32 + uint32.
INTEGERS = (("<u4", 4), ("<i4", 4), ("<u8", 8), ("<i8", 8))


@lru_cache(maxsize=1024)
def _sample(n: int, k: int, seed: int) -> npt.NDArray[np.int64]:
    # Cached (read-only): seeding a generator costs ~0.3 ms, more than the sample's use, and
    # a worker sees the same message counts again and again.
    if n <= k:
        out = np.arange(n)
    else:
        spread = np.linspace(0, n - 1, k // 2).round().astype(np.int64)
        rand = np.random.default_rng(seed).choice(n, k - spread.size, replace=False)
        out = np.unique(np.concatenate([spread, rand]))
    out.flags.writeable = False
    return out


def _agrees(values: F64, rows: Sequence[list[float]], idx: npt.NDArray[np.int64]) -> bool:
    expected = np.asarray(rows, dtype=np.float64)
    return expected.shape == values[idx].shape and bool(
        np.array_equal(values[idx], expected, equal_nan=True)
    )


Layout = tuple[tuple[int, str, int], ...]  # (byte offset, dtype, size) of each value
_LAYOUTS_SEEN: dict[Hashable, Layout] = {}  # layouts found, by `fixed_layout`'s key
_SEEN_MAX = 256


def fixed_layout(
    raw: npt.NDArray[np.uint8],
    row: Row,
    key: Hashable = None,
    dtypes: tuple[tuple[str, int], ...] = _LAYOUTS,
) -> F64 | None:
    """`raw` holds every payload of the channel as one (n, width) byte matrix.

    `key` names what fixes the layout (the schema, the selector, the width): a layout found
    for it before is tried first and, like a new one, kept only if a sample decoded
    generically agrees with it exactly. A worker sees the same schema file after file, and
    finding a layout costs about as much as reading every value through it.
    """
    # Arbitrary bytes read as floats are often NaN or out of range: expected, not an error.
    with np.errstate(all="ignore"):
        known = _LAYOUTS_SEEN.get(key) if key is not None else None
        if known is not None:
            values = _checked(raw, row, known, _KNOWN_CHECK)
            if values is not None:
                return values
        layout = _find_layout(raw, row, dtypes)
        if layout is None:
            return None
        values = _checked(raw, row, layout)
        if values is not None and key is not None:
            if len(_LAYOUTS_SEEN) >= _SEEN_MAX:
                _LAYOUTS_SEEN.clear()
            _LAYOUTS_SEEN[key] = layout
        return values


def _find_layout(
    raw: npt.NDArray[np.uint8], row: Row, dtypes: tuple[tuple[str, int], ...] = _LAYOUTS
) -> Layout | None:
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
        for dt, size in dtypes
        if width >= size
    }
    layout: list[tuple[int, str, int]] = []
    next_free = 0
    for k in range(d):
        want = target[:, k : k + 1]
        found = None
        for dt, size in dtypes:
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
    return tuple(layout)


def _checked(
    raw: npt.NDArray[np.uint8], row: Row, layout: Layout, samples: int = _SAMPLE
) -> F64 | None:
    """Every value read through `layout`, if a sample decoded generically agrees exactly."""
    n, width = raw.shape
    if n < 2 or any(offset + size > width for offset, _dt, size in layout):
        return None
    values = np.empty((n, len(layout)), dtype=np.float64)
    rows = raw if raw.flags.c_contiguous else np.ascontiguousarray(raw)
    for k, count, offset, dt, step in _runs(layout):
        # A run of same-typed values evenly spaced (an array field back to back, or with a
        # tag before each value as proto2's unpacked repeated fields): one strided view of
        # the bytes (unaligned reads are fine for numpy) and one converting copy.
        view = np.ndarray((n, count), dt, buffer=rows, offset=offset, strides=(width, step))
        values[:, k : k + count] = view
    check = _sample(n, samples, seed=2)
    if not _same_lead(raw, layout, check):
        return None
    return values if _agrees(values, [row(raw[i].tobytes()) for i in check], check) else None


def _same_lead(raw: npt.NDArray[np.uint8], layout: Layout, sample: npt.NDArray[np.int64]) -> bool:
    """Whether the bytes before the first value that the sample holds constant are the same
    in every message: the lengths and strings there (a JointState's joint names, a frame id,
    the counts of sequences) fix where the values sit and what they mean. Equal widths alone
    do not: another order of the same names, or a longer string before a shorter list, has
    the width of the layout's messages and would be read at the wrong offsets."""
    first = min(offset for offset, _dt, _size in layout)
    if first == 0:
        return True
    lead = raw[:, :first]
    seen = lead[sample]
    fixed = np.flatnonzero((seen == seen[0]).all(axis=0))
    return fixed.size == 0 or bool((lead[:, fixed] == seen[0, fixed]).all())


@lru_cache(maxsize=256)
def _runs(layout: Layout) -> tuple[tuple[int, int, int, str, int], ...]:
    """The layout as runs of evenly spaced values of one type: (first index, count, offset,
    dtype, step in bytes from one value to the next)."""
    runs: list[list[Any]] = []
    for k, (offset, dt, size) in enumerate(layout):
        last = runs[-1] if runs else None
        if last is not None and last[3] == dt:
            step = offset - last[2] if last[1] == 1 else last[4]
            if step >= size and last[2] + last[1] * step == offset:
                last[1] += 1
                last[4] = step
                continue
        runs.append([k, 1, offset, dt, size])
    return tuple((k, c, o, d, z) for k, c, o, d, z in runs)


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
    text = b"[" + b",".join(payloads) + b"]"
    try:
        # orjson parses numbers ~5x faster than the standard library, with the same
        # correctly rounded floats; what it refuses that json accepts (NaN and Infinity
        # literals, integers past 64 bits) goes to json.
        messages = orjson.loads(text)
    except orjson.JSONDecodeError:
        try:
            messages = json.loads(text)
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

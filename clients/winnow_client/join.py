"""Topics joined onto a role's main topic: an arm's commands and its gripper's on two topics.

Many robots publish one role on several topics: the arm's joint commands on one, the gripper's
on another (often only when it changes), or two arms of a bimanual robot on one each. A
dataset's config may join such topics onto the role's main topic (`action_join`,
`observation_join`), and the stream is assembled the same way on the server and in this
client:

- the **steps** are the main topic's messages, so the stream keeps its timing;
- each joined topic's vector is, at each step, either **held** at its latest message (`fill:
  "hold"`, the default for actions: a command stands until the next one, and a gripper
  commanded only when it changes would otherwise seem to move between its commands) or
  **interpolated** in time between its messages (`"interpolate"`, the default for
  observations: a sensor sampled at another rate, which held would read as a staircase); its
  columns come after the main topic's;
- before a joined topic's first message its first value is held, and the decoding notes say
  for how long (after its last, its last value);
- a joined dimension is prefixed with its topic (`/gripper/command:data[0]`) where its name
  says only its position, or where the stream has that name already; joint names stay as they
  are;
- joined topics are timed by their log times. Where the role's steps are on another clock (its
  `clock` is `header.stamp` or `publish_time`), the joined log times are put on that clock by
  the main topic's own offset between the two (`clock_offset`: the median of its messages'
  log time minus their time on the clock): a robot's clock and the recorder's may be seconds
  apart, and read as they are a gripper's commands would land that far off.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

MAX_JOINED = 8  # topics joined onto one role
_POSITIONAL = re.compile(r"^[\w.]*\[\d+\]$")  # `data[0]`, `axes[2]`, `[3]`: a position only
FILLS = ("hold", "interpolate")
DEFAULT_FILL = {"action": "hold", "observation": "interpolate"}

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Joined:
    values: F64  # (steps, main dims + joined dims)
    names: list[str]
    notes: list[str]


def held(steps: I64, times: I64, values: F64) -> tuple[F64, int]:
    """`values` (logged at `times`, ascending) at each step: the latest at or before it, the
    first before the first; and how many steps come before the first."""
    at = np.searchsorted(times, steps, side="right") - 1
    before = int(np.count_nonzero(at < 0))
    return values[np.maximum(at, 0)], before


def interpolated(steps: I64, times: I64, values: F64) -> tuple[F64, int]:
    """`values` (logged at `times`, ascending) interpolated at each step, column by column
    (held at the first value before the first and at the last after the last); and how many
    steps come before the first."""
    # Times relative to the first step, in float64: exact to the nanosecond for any episode.
    at = (steps - steps[0]).astype(np.float64)
    xs = (times - steps[0]).astype(np.float64)
    out = np.empty((steps.size, values.shape[1]), dtype=np.float64)
    for k in range(values.shape[1]):
        out[:, k] = np.interp(at, xs, values[:, k])
    return out, int(np.count_nonzero(steps < times[0]))


def clock_offset(log_ns: I64, clock_ns: I64) -> int | None:
    """How far the recorder's log times run ahead of the messages' own clock: the median over
    the main topic's messages (robust to a burst's delays); None without messages."""
    if not log_ns.size or log_ns.shape != clock_ns.shape:
        return None
    return int(np.median(log_ns.astype(np.int64) - clock_ns.astype(np.int64)))


def on_clock(times: I64, offset: int | None) -> I64:
    """Log times put on the main topic's clock (`clock_offset`)."""
    return times if not offset else times - np.int64(offset)


def offset_note(clock: str, offset: int) -> str:
    return (
        f"joined topics' log times put on {clock} by the main topic's offset between the two "
        f"({offset / 1e6:+.1f} ms)"
    )


def join(
    steps: I64,
    values: F64,
    names: Sequence[str],
    parts: Sequence[tuple[str, I64, F64, Sequence[str], str]],
) -> Joined:
    """The main stream (`steps`, `values`, `names`) with each joined (topic, times, values,
    names, fill) filled in at its steps, `fill` one of FILLS."""
    columns, out_names, notes = [values], list(names), []
    taken = set(out_names)
    for topic, times, vals, their, fill in parts:
        if not times.size or not steps.size:
            continue
        fn = interpolated if fill == "interpolate" else held
        column, before = fn(steps, times, vals)
        columns.append(column)
        for n in their:
            name = f"{topic}:{n}" if n in taken or _POSITIONAL.match(n) else n
            out_names.append(name)
            taken.add(name)
        if before:
            late = (int(times[0]) - int(steps[0])) / 1e9
            notes.append(
                f"{topic}'s first message comes {late:.3g} s after the first step: its first "
                f"value is held over the {before} step{'s' * (before != 1)} before it"
            )
    return Joined(np.concatenate(columns, axis=1) if len(columns) > 1 else values, out_names, notes)

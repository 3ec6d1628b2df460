"""A joint-state topic whose messages name different joints, read by joint name.

Real robots often publish one `/joint_states` from several drivers: the arm's at 50 Hz with its
seven joints, the gripper's at 10 Hz with its one. Read message by message, such a topic has no
one width (and a file whose messages list the same joints in another order would silently mix
them up). So, where the messages of a `JointState` topic do not all name the same joints in the
same order, the stream is assembled by name, the same way on the server and in this client:

- the **steps** are the messages of the joint set that carries the most values (joints times
  messages; the arm's, in the example), so the stream keeps that driver's timing;
- its joints are read from those messages, by name, whatever the order each message lists;
- every other joint is **interpolated in time** between its own messages at each step (held at
  its first value before its first message and at its last after its last one);
- a message that lists names but leaves the selected field empty (`effort: []`, as many
  drivers publish) says nothing about it and is left out.

The episode's decoding notes say that it was done and from which sets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from winnow_client.vectors import default_for, select

Names = tuple[str, ...]
MAX_JOINTS = 256  # distinct joint names read by name: a humanoid with hands has ~70
SETS_SHOWN = 4


def named_by_joints(schema_name: str, selector: str | None) -> bool:
    """Whether the vectors of this type and field are named by a parallel list of names
    (`JointState.name` names `position`, `velocity` and `effort`)."""
    d = default_for(schema_name)
    if d is None or d.names_from is None:
        return False
    return (selector or d.parts[0][0]) in (d.parts[0][0], *d.selectable)


def joint_names(message: Any, schema_name: str, selector: str | None) -> Names | None:
    """The names of the joints the message's vector holds, where `named_by_joints`; else
    None (also for a message whose name list is missing)."""
    if not named_by_joints(schema_name, selector):
        return None
    d = default_for(schema_name)
    assert d is not None and d.names_from is not None
    try:
        return tuple(str(x) for x in select(message, d.names_from))
    except (KeyError, TypeError):
        return None


def by_name_needed(names: Sequence[Names | None], rows: Sequence[Sequence[float]]) -> bool:
    """Whether the messages must be read by joint name: they name different joints, or list
    them in different orders, or some name joints but leave the field empty."""
    named = {n for n in names if n}
    if len(named) > 1:
        return True
    return bool(named) and any(not r for r in rows) and any(rows)


@dataclass(frozen=True)
class ByName:
    times: npt.NDArray[np.int64]  # the steps' log times, ascending
    values: npt.NDArray[np.float64]  # (steps, joints)
    names: list[str]
    note: str


def by_name(
    times: Sequence[int] | npt.NDArray[np.int64],
    names: Sequence[Names | None],
    rows: Sequence[Sequence[float]],
) -> ByName | None:
    """The stream assembled by joint name (see the module); None where `by_name_needed` is
    not, and the rows are read as they are.

    Raises ValueError when a message lists a different number of names than values."""
    if not by_name_needed(names, rows):
        return None
    t = np.asarray(times, dtype=np.int64)
    sets: dict[frozenset[str], list[int]] = {}  # joint set -> its messages, in time order
    empty = 0
    for i in np.argsort(t, kind="stable").tolist():
        row, n = rows[i], names[i] or ()
        if not row:
            empty += 1  # names without values for this field: nothing to read
            continue
        if len(n) != len(row) or len(set(n)) != len(n):
            raise ValueError(
                f"message {i} lists {len(n)} joint names ({len(set(n))} distinct) "
                f"for {len(row)} values"
            )
        sets.setdefault(frozenset(n), []).append(i)
    if not sets:
        return None
    first_seen = {key: k for k, key in enumerate(sets)}
    main = max(sets, key=lambda key: (len(key) * len(sets[key]), -first_seen[key]))
    steps = sets[main]
    # The main set's joints in its first message's order, then the others' as first seen.
    seen = dict.fromkeys(names[steps[0]] or ())
    for members in sets.values():
        seen.update(dict.fromkeys(n for n in names[members[0]] or () if n not in seen))
    columns = list(seen)
    if len(columns) > MAX_JOINTS:  # a hostile file: every message a new name
        raise ValueError(
            f"the messages name {len(columns)} distinct joints; at most {MAX_JOINTS} are read "
            "by name"
        )
    col = {n: k for k, n in enumerate(columns)}
    step_t = t[steps]
    values = np.empty((len(steps), len(columns)), dtype=np.float64)
    for s, i in enumerate(steps):
        values[s, [col[n] for n in names[i] or ()]] = rows[i]
    # Every other joint from all the messages that name it, in time order.
    others = columns[len(main) :]
    samples: dict[str, tuple[list[int], list[float]]] = {n: ([], []) for n in others}
    for key, members in sets.items():
        if key != main:
            for i in members:
                for n, v in zip(names[i] or (), rows[i], strict=True):
                    if n in samples:
                        samples[n][0].append(int(t[i]))
                        samples[n][1].append(float(v))
    # Times relative to the first step, in float64: exact to the nanosecond for any episode.
    at = (step_t - step_t[0]).astype(np.float64)
    for n, (ts, vs) in samples.items():
        x = np.asarray(ts, dtype=np.int64)
        keep = np.argsort(x, kind="stable")
        xs = (x[keep] - step_t[0]).astype(np.float64)
        values[:, col[n]] = np.interp(at, xs, np.asarray(vs, dtype=np.float64)[keep])
    orders = len({names[i] for i in steps})
    return ByName(step_t, values, columns, _note(sets, main, others, orders, empty))


def _note(
    sets: dict[frozenset[str], list[int]],
    main: frozenset[str],
    others: list[str],
    orders: int,
    empty: int,
) -> str:
    def one(key: frozenset[str]) -> str:
        shown = ", ".join(n[:40] for n in sorted(key)[:3]) + (", …" if len(key) > 3 else "")
        return f"{len(key)} joint{'s' * (len(key) != 1)} ({shown}) in {len(sets[key])} messages"

    said = []
    if len(sets) > 1:
        rest = ", ".join(n[:40] for n in others[:6]) + (", …" if len(others) > 6 else "")
        listed = "; ".join(one(k) for k in list(sets)[:SETS_SHOWN])
        if len(sets) > SETS_SHOWN:
            listed += f"; and {len(sets) - SETS_SHOWN} more"
        said.append(
            f"the messages name {len(sets)} different joint sets ({listed})"
            + f": each step is a message of the set of {len(main)}, and the other joints "
            f"({rest}) are interpolated in time between their own messages"
        )
    if orders > 1:
        said.append("the messages list the joints in different orders, read by joint name")
    if empty:
        said.append(f"{empty} message{'s' * (empty != 1)} name joints but leave this field empty")
    return "; ".join(said)

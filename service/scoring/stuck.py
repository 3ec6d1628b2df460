"""A joint whose reading stops while its command goes on: a stuck encoder, a servo that lost
torque or a joint jammed against something. The rest of the robot moves, so the stream as a
whole never freezes (`frozen_stream` does not see it); the joint's own reading holds exactly one
value while the action for the same joint sweeps a good part of its range.

The reading and the command are paired by dimension name (a JointState and its commands both
name the joints), or position by position where the dataset's policy says the actions are
absolute joint targets. Grippers are left out by name: a gripper closed on an object holds
still while its command squeezes on, which is a grasp, not a fault; so are commands that are
switches (`discrete_dims`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

_POSITIONAL = re.compile(r"^(.*\[\d+\]|\d+)$")  # data[3], [3]: a place, not a joint's name
_GRIPPER = re.compile(r"grip|finger|hand|claw|jaw|tool", re.I)
SWEEP = 0.1  # of the joint's range over the episode: how far the command must move meanwhile


@dataclass(frozen=True)
class Stuck:
    name: str
    value: float  # the reading it held
    start_s: float  # from the observations' first step
    seconds: float
    moved: float  # how far the command went meanwhile


def pairs(
    obs_names: Sequence[str],
    act_names: Sequence[str],
    absolute: bool,
    obs_width: int,
    act_width: int,
) -> list[tuple[int, int]]:
    """(observation column, action column) of each joint both streams carry."""
    index = {n: k for k, n in enumerate(act_names) if not _POSITIONAL.match(n)}
    found = [(d, index[n]) for d, n in enumerate(obs_names) if n in index]
    if not found and absolute:
        found = [(i, i) for i in range(min(obs_width, act_width))]
    return [
        (d, k)
        for d, k in found
        if not _GRIPPER.search(obs_names[d] if d < len(obs_names) else "")
        and not _GRIPPER.search(act_names[k] if k < len(act_names) else "")
    ]


def stuck_joints(
    obs: F64,
    t_obs: I64,
    act: F64,
    t_act: I64,
    joined: Sequence[tuple[int, int]],
    names: Sequence[str],
    min_seconds: float,
    switches: npt.NDArray[np.bool_],
) -> list[Stuck]:
    """Per paired joint, its longest stretch of one reading lasting `min_seconds` or more while
    other readings change and its command sweeps SWEEP of the joint's range."""
    found: list[Stuck] = []
    if obs.shape[0] < 3 or obs.shape[1] < 2 or act.shape[0] < 2:
        return found
    origin = int(t_obs[0])
    for d, k in joined:
        if d >= obs.shape[1] or k >= act.shape[1] or switches[k]:
            continue
        col = obs[:, d]
        same = np.diff(col) == 0  # NaN never equals itself: a gap in the readings ends a run
        if not same.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate(([0], same.astype(np.int8), [0]))))
        starts, ends = edges[0::2], edges[1::2]  # rows starts..ends hold one value
        seconds = (t_obs[ends] - t_obs[starts]) / 1e9
        command = act[:, k]
        scale = max(_span(command), _span(col))
        best: Stuck | None = None
        for i in np.flatnonzero(seconds >= min_seconds).tolist():
            a, b = int(starts[i]), int(ends[i])
            others = np.delete(obs[a : b + 1], d, axis=1)
            # NaN compares False: a reading with a gap in the stretch does not count as moving.
            if not (others.max(axis=0) > others.min(axis=0)).any():
                continue  # the whole robot's readings stopped: frozen_stream says so
            lo, hi = np.searchsorted(t_act, [t_obs[a], t_obs[b]], side="right")
            window = command[max(lo - 1, 0) : hi]
            window = window[np.isfinite(window)]
            if window.size < 2:
                continue
            moved = float(window.max() - window.min())
            if moved <= 0 or moved < SWEEP * scale:
                continue
            if best is None or seconds[i] > best.seconds:
                best = Stuck(
                    names[d] if d < len(names) else f"[{d}]",
                    float(col[a]),
                    (int(t_obs[a]) - origin) / 1e9,
                    float(seconds[i]),
                    moved,
                )
        if best is not None:
            found.append(best)
    return found


def _span(x: F64) -> float:
    finite = x[np.isfinite(x)]
    return float(finite.max() - finite.min()) if finite.size else 0.0

"""Discontinuities: one step in which a dimension moves a large share of its range, many
times its usual largest step.

A teleop device that reconnected and reported another pose, an IK solution that flipped
(elbow up to elbow down), an encoder that read garbage for one message, a state estimate
reset: the stream teleports. Nothing else flags it — the values are finite and in range, and
one spike in thousands of steps barely moves the episode's mean jerk — but a policy trained
on it learns to teleport.

A step is a jump when it moves a dimension by more than `fraction` of that dimension's range
over the episode *and* more than JUMP_RATIO times the dimension's 99th-percentile step (so a
slow recording's ordinary large steps are not jumps). Left out: switch dimensions (2 or 3
distinct values: a gripper's open/close is a jump by nature), dimensions named like a
gripper (a trigger squeezed at once), steps across a pause in the stream (`timing_gap`'s
business: the robot moved while nothing was logged), and streams of fewer than MIN_STEPS.
Angles that wrap and quaternions that flip sign were made continuous when decoded.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from service.scoring import metrics

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

JUMP_RATIO = 10.0
MIN_STEPS = 20
PAUSE_FACTOR = 3.0  # a step longer than this many median intervals spans a pause
_GRIPPER = re.compile(r"grip|finger|hand|claw|jaw|trigger", re.I)


@dataclass(frozen=True)
class Jump:
    dim: int
    name: str
    step: int  # the row the jump lands on
    at_s: float  # its time from the stream's start
    size: float  # |change| in that step
    share: float  # of the dimension's range over the episode
    ratio: float  # to the dimension's 99th-percentile step


def largest_jump(
    values: F64,
    t_ns: I64,
    names: Sequence[str],
    switches: npt.NDArray[np.bool_] | None = None,
) -> Jump | None:
    """The largest step as a share of its dimension's range among the steps that are many
    times that dimension's usual largest (None: fewer than MIN_STEPS, or no such step)."""
    if values.ndim != 2 or values.shape[0] < MIN_STEPS or values.shape[1] == 0:
        return None
    v = np.asarray(values, dtype=np.float64).T
    with np.errstate(all="ignore"):
        step = np.abs(np.diff(v, axis=1))
        dt = np.diff(t_ns).astype(np.float64)
        median = metrics.median(dt) if dt.size else 0.0
        if median > 0:
            step[:, dt > PAUSE_FACTOR * median] = 0.0
        step[~np.isfinite(step)] = 0.0
    skip = np.zeros(v.shape[0], dtype=bool) if switches is None else switches.copy()
    for d in range(v.shape[0]):
        if d < len(names) and _GRIPPER.search(names[d]):
            skip[d] = True
    rows = np.flatnonzero(~skip & _may_jump(step))
    if rows.size == 0:
        return None
    sub = step[rows]
    with np.errstate(all="ignore"):
        w = v[rows]
        ok = np.isfinite(w)
        span = np.where(ok, w, -np.inf).max(axis=1) - np.where(ok, w, np.inf).min(axis=1)
        usual = np.percentile(sub, 99, axis=1)
        share = sub / np.where(span > 0, span, np.inf)[:, None]
        ratio = sub / np.maximum(usual, 1e-12)[:, None]
    share[ratio <= JUMP_RATIO] = 0.0
    flat = int(np.argmax(share))
    r, k = divmod(flat, share.shape[1])
    if share[r, k] <= 0:
        return None
    d = int(rows[r])
    return Jump(
        dim=d,
        name=names[d] if d < len(names) else f"[{d}]",
        step=int(k + 1),
        at_s=float(t_ns[k + 1] - t_ns[0]) / 1e9,
        size=float(sub[r, k]),
        share=float(share[r, k]),
        ratio=float(ratio[r, k]),
    )


def _may_jump(step: F64) -> npt.NDArray[np.bool_]:
    """Per dimension (row): whether its largest step can be over JUMP_RATIO times its
    99th-percentile step, by a bound that needs no sort.

    np.percentile's 99th interpolates up from the sorted value at index lo = ⌊0.99·(n−1)⌋.
    The lo+1 steps at or below that index are each at most that value and the rest at most
    the largest step M, so sum ≤ (lo+1)·s_lo + (n−lo−1)·M gives s_lo ≥ L. Where M ≤
    JUMP_RATIO·L no step is a jump, and the sort is skipped: in smooth motion every
    dimension, since the mean step is well over a tenth of the largest. The margin absorbs
    the rounding of the sum, so the bound never rules out a real jump."""
    n = step.shape[1]
    lo = int(np.floor(0.99 * (n - 1)))
    top = step.max(axis=1)
    total = step.sum(axis=1)
    bound = (total - (n - lo - 1) * top) / (lo + 1) - 1e-9 * (total + top)
    out: npt.NDArray[np.bool_] = top > JUMP_RATIO * np.maximum(bound, 1e-12) * (1 - 1e-9)
    return out


def judge(
    role: str,
    values: F64,
    t_ns: I64,
    names: Sequence[str],
    switches: npt.NDArray[np.bool_] | None,
    fraction: float | None,
) -> tuple[float, str | None]:
    """(the metric: the largest jump's share of its range, 0 without one; the flag's detail
    when that share is over `fraction`, else None)."""
    jump = largest_jump(values, t_ns, names, switches)
    if jump is None:
        return 0.0, None
    if fraction is None or jump.share <= fraction:
        return jump.share, None
    return jump.share, (
        f"the {role} jump in one step at {jump.at_s:.2f} s: {jump.name} moves {jump.size:.3g} "
        f"({jump.share:.0%} of its range), {jump.ratio:.0f}× its usual largest step"
    )


WHY = "a teleop device that reconnected, an IK solution that flipped, an encoder glitch?"

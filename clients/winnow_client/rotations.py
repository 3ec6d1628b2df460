"""Orientations read as continuous rotations: quaternions on one hemisphere, angles unwrapped.

q and −q are the same rotation, and recorders switch between them: a pipeline that keeps
w ≥ 0 flips all four signs as a wrist turns past 180°, and a rotation matrix converted to a
quaternion (forward kinematics, tf) can come out with either sign from one step to the next.
Read as numbers, each flip is a jump of up to 2 in every component: its third difference
alone makes a smooth episode the dataset's jerkiest, widens the range a policy seems to use
and skews the mean a trainer normalises by. So a stream's quaternions are put on one
hemisphere, step by step (each sign chosen nearest the step before), on the server before
scoring and in the client before training alike.

A quaternion is four consecutive dimensions named `<prefix>.x`, `.y`, `.z`, `.w` or bare `x`,
`y`, `z`, `w`, in any order (what the flattening rules name a geometry_msgs/Quaternion, a
foxglove.Quaternion or a JSON object with those keys), whose finite rows are unit length.
Four such names on values that are not unit length are something else: left as they are.

An angle that wraps (a continuous joint a driver reports in [−π, π), a gripper's roll near ±π
in Euler angles, a heading in [0, 360°)) jumps by a whole turn between two steps that are a
few degrees apart. A dimension is read unwrapped when every one of its jumps of more than half
a turn is such a wrap: its values stay within one turn (−π…π or 0…2π, or the same in degrees)
each jump goes from near one end of that range to near the other, and across it the angle moves
no more than it does elsewhere. Any other jump (a glitch inside the range, a switch between two
values near the ends) leaves the dimension as recorded.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
_AXES = frozenset("xyzw")
_UNIT_TOLERANCE = 0.05  # |‖q‖ − 1| of a float32 or hand-normalised quaternion is far below it
_UNIT_SHARE = 0.95  # of the finite rows: a few glitched rows do not hide a quaternion
# (half a turn, how near an end of the range a wrap starts and lands, the unit's name)
_TURNS = ((math.pi, 0.5, "rad"), (180.0, 30.0, "°"))
_SLACK = 1e-6  # values a rounding past the range's end
_NARROWEST_WRAP = min(2 * (half - margin) for half, margin, _ in _TURNS)


def continuous(names: Sequence[str], values: F64) -> tuple[F64, list[str]]:
    """`values` with its quaternions on one hemisphere and its wrapped angles unwrapped, and
    the notes that say what was done (the input is not modified)."""
    values, turned = one_hemisphere(names, values)
    values, unwrapped = unwrap_angles(names, values)
    return values, turned + unwrapped


def quaternion_groups(names: Sequence[str]) -> list[tuple[str, list[int]]]:
    """(prefix, the four columns) of each run of names `<prefix>.{x,y,z,w}`."""
    return [(prefix, list(cols)) for prefix, cols in _groups(tuple(names))]


@functools.lru_cache(maxsize=256)  # a topic's names repeat in every episode of its dataset
def _groups(names: tuple[str, ...]) -> tuple[tuple[str, tuple[int, ...]], ...]:
    found: list[tuple[str, tuple[int, ...]]] = []
    i = 0
    while i + 4 <= len(names):
        parts = [n.rpartition(".") for n in names[i : i + 4]]
        prefixes = {p[0] for p in parts}
        if len(prefixes) == 1 and {p[2] for p in parts} == _AXES:
            found.append((parts[0][0], tuple(range(i, i + 4))))
            i += 4
        else:
            i += 1
    return tuple(found)


def one_hemisphere(names: Sequence[str], values: F64) -> tuple[F64, list[str]]:
    """`values` with each named quaternion's sign made continuous from step to step, and a
    note per quaternion whose sign flipped (the input is not modified)."""
    if values.ndim != 2 or values.shape[0] < 2:
        return values, []
    out = values
    notes: list[str] = []
    for prefix, group in _groups(tuple(names)):
        cols = list(group)
        if cols[-1] >= values.shape[1]:
            continue
        q = values[:, cols]
        rows = np.flatnonzero(np.isfinite(q).all(axis=1))
        if rows.size < 2:
            continue
        q = q[rows]
        norm = np.sqrt(np.einsum("ij,ij->i", q, q))
        if np.count_nonzero(np.abs(norm - 1.0) < _UNIT_TOLERANCE) < _UNIT_SHARE * rows.size:
            continue
        flipped = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
        flips = int(np.count_nonzero(flipped))
        if not flips:
            continue
        sign = np.cumprod(np.where(flipped, -1.0, 1.0))
        if out is values:
            out = values.copy()
        out[rows[1:, None], cols] = q[1:] * sign[:, None]
        first = int(rows[1:][flipped][0])
        label = f"{prefix}.x/y/z/w" if prefix else "x/y/z/w"
        notes.append(
            f"{label}: the quaternion's sign flips {flips} time{'s' * (flips != 1)} (first at "
            f"step {first}); q and −q are one rotation, read as one continuous rotation"
        )
    return out, notes


def _wraps(x: F64, half: float, margin: float) -> int:
    """How many times `x` (one dimension's finite values, in step order) wraps around a turn
    of 2 × `half`; 0 when it does not, or when one of its big jumps is something else."""
    dx = np.diff(x)
    jumps = np.flatnonzero(np.abs(dx) > half)
    if not jumps.size:
        return 0
    a, b = x[jumps], x[jumps + 1]
    lo, hi = float(x.min()), float(x.max())
    if lo >= -half - _SLACK and hi <= half + _SLACK:  # −half … half
        ok = (np.abs(a) >= half - margin) & (np.abs(b) >= half - margin)
    elif lo >= -_SLACK and hi <= 2 * half + _SLACK:  # 0 … 2 × half
        ok = (np.minimum(a, b) <= margin) & (np.maximum(a, b) >= 2 * half - margin)
    else:
        return 0
    if not ok.all():
        return 0
    # Across a wrap the angle moves as it does elsewhere: a switch between two values near the
    # ends (a bang-bang command of ±3) jumps where the values otherwise hold still.
    steady = np.abs(np.delete(dx, jumps))
    typical = float(np.percentile(steady, 99)) if steady.size else 0.0
    across = 2 * half - np.abs(dx[jumps])
    return int(jumps.size) if typical > 0 and bool((across <= 3 * typical).all()) else 0


def unwrap_angles(names: Sequence[str], values: F64) -> tuple[F64, list[str]]:
    """`values` with each wrapped angle unwrapped (see the module's note), and a note per
    dimension unwrapped (the input is not modified)."""
    if values.ndim != 2 or values.shape[0] < 2:
        return values, []
    # Only a dimension spanning nearly a whole turn can wrap: one pass over column-major
    # values (a reduction down a row-major (1500, 14) array costs 5x more) rules out the rest.
    cols = values.T if values.flags.f_contiguous else np.ascontiguousarray(values.T)
    with np.errstate(invalid="ignore"):
        narrow = cols.max(axis=1) - cols.min(axis=1) < _NARROWEST_WRAP  # NaN: looked at
    out = values
    notes: list[str] = []
    for d in np.flatnonzero(~narrow).tolist():
        rows = np.flatnonzero(np.isfinite(values[:, d]))
        x = values[rows, d]
        hit = next(((h, u, w) for h, m, u in _TURNS if (w := _wraps(x, h, m))), None)
        if hit is None:
            continue
        half, unit, wraps = hit
        if out is values:
            out = values.copy()
        out[rows, d] = np.unwrap(x, period=2 * half)
        first = int(rows[1:][np.abs(np.diff(x)) > half][0])
        name = names[d] if d < len(names) else f"[{d}]"
        turn = "2π" if unit == "rad" else "360°"
        notes.append(
            f"{name}: an angle that wraps around {wraps} time{'s' * (wraps != 1)} (first at "
            f"step {first}); read unwrapped (x and x ± {turn} are one angle)"
        )
    return out, notes

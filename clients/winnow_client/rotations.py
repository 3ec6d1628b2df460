"""Orientation quaternions read as one continuous rotation.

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
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
_AXES = frozenset("xyzw")
_UNIT_TOLERANCE = 0.05  # |‖q‖ − 1| of a float32 or hand-normalised quaternion is far below it
_UNIT_SHARE = 0.95  # of the finite rows: a few glitched rows do not hide a quaternion


def quaternion_groups(names: Sequence[str]) -> list[tuple[str, list[int]]]:
    """(prefix, the four columns) of each run of names `<prefix>.{x,y,z,w}`."""
    found: list[tuple[str, list[int]]] = []
    i = 0
    while i + 4 <= len(names):
        parts = [n.rpartition(".") for n in names[i : i + 4]]
        prefixes = {p[0] for p in parts}
        if len(prefixes) == 1 and {p[2] for p in parts} == _AXES:
            found.append((parts[0][0], list(range(i, i + 4))))
            i += 4
        else:
            i += 1
    return found


def one_hemisphere(names: Sequence[str], values: F64) -> tuple[F64, list[str]]:
    """`values` with each named quaternion's sign made continuous from step to step, and a
    note per quaternion whose sign flipped (the input is not modified)."""
    if values.ndim != 2 or values.shape[0] < 2:
        return values, []
    out = values
    notes: list[str] = []
    for prefix, cols in quaternion_groups(names):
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

"""A validation split with no leakage: whole groups go to one side.

Episodes that share a value of the split key (a robot, an operator, a session) form a group,
and so do episodes with the same bytes (sha256): the two relations are joined, so a group is
a connected component of both. Components are ordered by a seeded hash of their members and
taken into validation until it holds at least the asked fraction of the episodes (never all
of them when there are two components or more).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Split:
    validation: list[bool]  # per episode
    groups: dict[str, list[str]]  # "train" / "validation" -> the split-key values on that side


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def split(groups: Sequence[str], shas: Sequence[str], fraction: float, seed: int = 0) -> Split:
    n = len(groups)
    if not 0.0 < fraction < 1.0:
        raise ValueError("the validation fraction must be between 0 and 1 (exclusive)")
    parent = list(range(n))
    first: dict[tuple[str, str], int] = {}
    for i, (g, s) in enumerate(zip(groups, shas, strict=True)):
        for key in (("g", g), ("s", s)) if s else (("g", g),):
            j = first.setdefault(key, i)
            a, b = _find(parent, i), _find(parent, j)
            if a != b:
                parent[max(a, b)] = min(a, b)
    members: dict[int, list[int]] = {}
    for i in range(n):
        members.setdefault(_find(parent, i), []).append(i)

    def order(root: int) -> str:
        names = sorted({groups[i] for i in members[root]} | {shas[i] for i in members[root]})
        return hashlib.sha256((f"{seed}\0" + "\0".join(names)).encode()).hexdigest()

    roots = sorted(members, key=order)
    want = fraction * n
    val = [False] * n
    taken = 0
    for k, root in enumerate(roots):
        if taken >= want or (k == len(roots) - 1 and taken > 0) or len(roots) < 2:
            break
        for i in members[root]:
            val[i] = True
        taken += len(members[root])
    sides: dict[str, set[str]] = {"train": set(), "validation": set()}
    for i in range(n):
        sides["validation" if val[i] else "train"].add(groups[i])
    return Split(val, {side: sorted(v) for side, v in sides.items()})

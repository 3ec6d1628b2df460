"""Domains as any grouping: the cells a mix apportions over when it weighs groups (task,
embodiment, robot, operator, a metadata key) rather than datasets. Pure numpy.

A cell is (dataset, group value): the episodes of one pool that share the value. A group's
weight comes from the strategy applied to the groups' sizes (or from a stored weight set), and
is split over the datasets that hold the group in proportion to their eligible episodes of it
(`within="proportional"`, the default) or equally (`within="equal"`). Every cell draws on its
own seeded generator, so a cell's draw does not depend on the others.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from service.mixing import weights

F64 = npt.NDArray[np.float64]
BY_DATASET = "dataset"
BUILTIN = ("dataset", "task", "embodiment", "robot_id", "operator")
# What group_weights can weigh (quality-weighted groups: service/mixing/manifest.py).
GROUP_STRATEGIES = ("uniform", "proportional", "temperature", "task-balanced", "weights")


@dataclass(frozen=True)
class Cell:
    pool: int  # index into the sorted pools
    group: str
    members: npt.NDArray[np.int64]  # positions in the pool
    episodes: int
    steps: float


def cells_of(
    codes_per_pool: Sequence[npt.NDArray[np.int32] | None],
    names_per_pool: Sequence[Sequence[str]],
    steps_per_pool: Sequence[F64],
) -> list[Cell]:
    """One cell per (pool, group value present in it), pools in order, values by code."""
    out: list[Cell] = []
    for i, (codes, names, steps) in enumerate(
        zip(codes_per_pool, names_per_pool, steps_per_pool, strict=True)
    ):
        if codes is None or codes.size == 0:
            continue
        # One stable sort splits the pool by code, each part in ascending position: the same
        # members as a scan per code, in O(n log n) rather than O(n · groups).
        order = np.argsort(codes, kind="stable").astype(np.int64)
        present, starts, counts = np.unique(codes[order], return_index=True, return_counts=True)
        for code, lo, k in zip(present.tolist(), starts.tolist(), counts.tolist(), strict=True):
            members = order[lo : lo + k]
            name = names[int(code)]
            out.append(Cell(i, name, members, int(k), float(steps[members].sum())))
    return out


def group_weights(
    names: Sequence[str],
    sizes: F64,
    strategy: str,
    *,
    temperature: float | None = None,
    alpha: float | None = None,
    stored: Mapping[str, float] | None = None,
    missing: str = "zero",
) -> tuple[F64, list[str]]:
    """Weights over the groups `names` (sorted) of the sizes `sizes`, with notes."""
    notes: list[str] = []
    if strategy in ("uniform", "task-balanced"):
        return weights.uniform_weights(sizes), notes
    if strategy == "proportional":
        return weights.proportional_weights(sizes), notes
    if strategy == "temperature":
        if alpha is not None:
            return weights.exponent_weights(sizes, alpha), notes
        return weights.temperature_weights(
            sizes, 1.0 if temperature is None else temperature
        ), notes
    if strategy != "weights":
        raise ValueError(f"strategy={strategy} cannot weigh groups; use one of {GROUP_STRATEGIES}")
    assert stored is not None
    return from_set(names, sizes, stored, missing, temperature=temperature)


def from_set(
    names: Sequence[str],
    sizes: F64,
    stored: Mapping[str, float],
    missing: str,
    *,
    temperature: float | None = None,
) -> tuple[F64, list[str]]:
    """A stored weight set over the eligible groups. Listed groups with no eligible episode
    are dropped (their weight spread over the rest, by renormalising). Groups the set does not
    list get `missing`: "zero", or the share a fallback strategy (uniform, proportional,
    temperature) gives them over all groups, the listed ones sharing the rest as the set says.
    """
    notes: list[str] = []
    live = np.asarray(sizes, dtype=np.float64) > 0
    listed = np.array([name in stored for name in names], dtype=bool)
    absent = sorted(set(stored) - {n for n, ok in zip(names, live, strict=True) if ok})
    if absent:
        notes.append(
            f"the weight set names groups with no eligible episode: {', '.join(absent)}; "
            "the other groups share their weight"
        )
    raw = np.array([float(stored.get(name, 0.0)) for name in names]) * live
    unlisted = live & ~listed
    if missing == "zero" or not unlisted.any():
        if unlisted.any():
            notes.append(
                "groups not in the weight set get nothing (missing=zero): "
                + ", ".join(n for n, u in zip(names, unlisted, strict=True) if u)
            )
        total = raw.sum()
        if total <= 0:
            raise ValueError("the weight set gives no weight to any eligible group")
        return raw / total, notes
    fallback, _ = group_weights(names, sizes, missing, temperature=temperature)
    share = float(fallback[unlisted].sum())
    out = np.where(unlisted, fallback, 0.0)
    # The listed groups share what the fallback leaves; with nothing listed, the fallback alone.
    out = out + raw / raw.sum() * (1.0 - share) if raw.sum() > 0 else out / out.sum()
    notes.append(
        f"groups not in the weight set get their {missing} share ({share:.3f} in all): "
        + ", ".join(n for n, u in zip(names, unlisted, strict=True) if u)
    )
    return out, notes


def cell_weights(cells: Sequence[Cell], group_w: Mapping[str, float], within: str) -> F64:
    """Each cell's weight: its group's, split over the group's cells."""
    totals: dict[str, float] = {}
    counts: dict[str, int] = {}
    for c in cells:
        totals[c.group] = totals.get(c.group, 0.0) + c.episodes
        counts[c.group] = counts.get(c.group, 0) + 1
    out = np.zeros(len(cells))
    for j, c in enumerate(cells):
        g = group_w.get(c.group, 0.0)
        if within == "equal":
            out[j] = g / counts[c.group]
        elif totals[c.group] > 0:
            out[j] = g * c.episodes / totals[c.group]
    return out


def sizes_by_group(cells: Sequence[Cell], size_by: str) -> tuple[list[str], F64]:
    """The groups in sorted order and their sizes (episodes or steps, over every dataset)."""
    sizes: dict[str, float] = {}
    for c in cells:
        sizes[c.group] = sizes.get(c.group, 0.0) + (c.steps if size_by == "steps" else c.episodes)
    names = sorted(sizes)
    return names, np.array([sizes[n] for n in names], dtype=np.float64)

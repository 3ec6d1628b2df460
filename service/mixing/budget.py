"""Budgeted subsets (Re-Mix's "20 % of the data"): how many episodes each cell gives when a
mix takes at most a fraction of the eligible data, each cell at most all of itself. Pure numpy.

Water-filling: every cell is offered its weight's share of the budget; a cell that cannot give
that much gives all it has, and what it could not give is offered again to the cells not yet
full, in proportion to their weights, until the budget is spent or every cell is full. Counts
are whole episodes (largest remainder, never above a cell's size); a budget in steps takes, in
each cell, the longest prefix of its shuffled episodes that fits the cell's step share.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from service.mixing import sampling

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


def fill(weights: F64, capacity: F64, total: float) -> F64:
    """Each cell's share of `total` (in capacity's unit), at most its capacity."""
    w = np.asarray(weights, dtype=np.float64)
    cap = np.asarray(capacity, dtype=np.float64)
    out = np.zeros_like(cap)
    left = min(float(total), float(cap[w > 0].sum()))
    open_ = (w > 0) & (cap > 0)
    while left > 1e-9 and open_.any():
        offer = w * open_ / w[open_].sum() * left
        take = np.minimum(offer, cap - out)
        out += take
        left -= float(take.sum())
        open_ &= out < cap - 1e-12
    return out


def episode_counts(shares: F64, capacity: I64) -> I64:
    """Whole episodes from fractional shares: the floors, then the largest remainders among
    the cells with room, so the counts sum to round(sum(shares)) and stay within capacity."""
    counts = np.minimum(np.floor(shares + 1e-9).astype(np.int64), capacity)
    want = round(float(shares.sum()))
    rest = shares - counts
    for j in np.lexsort((np.arange(len(shares)), -rest)).tolist():
        if counts.sum() >= want:
            break
        if counts[j] < capacity[j] and shares[j] > 0:
            counts[j] += 1
    return counts


def step_prefix(steps: F64, share: float, rng: np.random.Generator) -> I64:
    """Positions of the episodes a cell gives for `share` steps: a shuffled order's longest
    prefix whose steps fit."""
    order = rng.permutation(steps.size)
    fits = np.cumsum(steps[order]) <= share + 1e-9
    k = int(np.argmin(fits)) if not fits.all() else steps.size
    return order[:k].astype(np.int64)


def draw_without_replacement(size: int, k: int, rng: np.random.Generator) -> I64:
    return sampling.draw(size, min(k, size), rng, replacement=False)

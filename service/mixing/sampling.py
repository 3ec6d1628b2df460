"""Exact counts and reproducible draws: pure numpy.

Counts: largest-remainder (Hamilton) apportionment gives exactly n, each dataset within one of
n·p_i; ties go to the dataset listed first (names are sorted). `multinomial` draws them as the
course does. Draws: without replacement, cycling fresh permutations when a dataset is smaller
than its share (the course's sampler silently returned fewer); with replacement on request.
Every draw is seeded by (seed, dataset name), so a dataset's draw does not depend on the others.
"""

from __future__ import annotations

import hashlib

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]


def apportion(weights: npt.NDArray[np.float64], n: int) -> I64:
    quotas = np.asarray(weights, dtype=np.float64) * n
    counts = np.floor(quotas).astype(np.int64)
    short = n - int(counts.sum())
    if short > 0:
        remainders = quotas - counts
        order = np.lexsort((np.arange(len(quotas)), -remainders))
        eligible = [i for i in order if weights[i] > 0]
        for i in eligible[:short]:
            counts[i] += 1
    return counts


def multinomial(weights: npt.NDArray[np.float64], n: int, seed: int) -> I64:
    rng = np.random.default_rng([seed, 0x6D75])
    return rng.multinomial(n, weights / weights.sum()).astype(np.int64)


def dataset_rng(seed: int, dataset: str) -> np.random.Generator:
    tag = int.from_bytes(hashlib.sha256(dataset.encode()).digest()[:8], "little")
    return np.random.default_rng([seed, tag])


def draw(size: int, k: int, rng: np.random.Generator, *, replacement: bool) -> I64:
    """k indices into a dataset of `size` episodes."""
    if k == 0 or size == 0:
        return np.empty(0, dtype=np.int64)
    if replacement:
        return rng.integers(0, size, k, dtype=np.int64)
    full, rest = divmod(k, size)
    parts = [rng.permutation(size) for _ in range(full)]
    if rest:
        parts.append(rng.permutation(size)[:rest])
    return np.concatenate(parts).astype(np.int64)


def repeats(indices: I64) -> tuple[int, int]:
    """(entries that repeat an earlier one, most times one episode appears)."""
    if indices.size == 0:
        return 0, 0
    counts = np.bincount(indices)
    return int(indices.size - np.count_nonzero(counts)), int(counts.max())

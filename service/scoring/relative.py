"""Relative rules: thresholds from the dataset as it is *now*, evaluated at query time.

Nothing about them is stored per episode, so they cannot go stale while episodes stream in:
every query computes the dataset's current statistics (one aggregate per dataset) and judges
each episode against them.

- `length_outlier`: |length − mean| > 3σ (the course rule), or with the `mad` rule a robust
  z-score 0.6745·|length − median| / MAD > 3.5 (Iglewicz & Hoaglin).
- `jerk_outlier`: jerk > mean + 2σ (the course report's "high jerk" count).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

RELATIVE_REASONS = ("length_outlier", "jerk_outlier")
SIGMA_LENGTH = 3.0
SIGMA_JERK = 2.0
MAD_Z = 3.5
MAD_SCALE = 0.6745


@dataclass(frozen=True)
class Moments:
    count: int
    mean: float
    std: float  # population σ, as numpy's default and the course use

    @classmethod
    def of(cls, count: int, total: float, total_sq: float) -> Moments:
        if count == 0:
            return cls(0, math.nan, math.nan)
        mean = total / count
        var = max(0.0, total_sq / count - mean * mean)
        return cls(count, mean, math.sqrt(var))


@dataclass(frozen=True)
class Baseline:
    """A dataset's relative thresholds; a bound is None when it cannot flag anything."""

    dataset: str
    rule: str
    length: Moments
    jerk: Moments
    length_lo: float | None
    length_hi: float | None
    jerk_hi: float | None
    length_median: float | None = None
    length_mad: float | None = None

    def length_outlier(self, length: float | None) -> bool:
        if length is None or self.length_lo is None or self.length_hi is None:
            return False
        return length < self.length_lo or length > self.length_hi

    def jerk_outlier(self, jerk: float | None) -> bool:
        return jerk is not None and self.jerk_hi is not None and jerk > self.jerk_hi

    def length_mask(self, lengths: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        if self.length_lo is None or self.length_hi is None:
            return np.zeros(lengths.shape, dtype=bool)
        return (lengths < self.length_lo) | (lengths > self.length_hi)

    def jerk_mask(self, jerks: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        if self.jerk_hi is None:
            return np.zeros(jerks.shape, dtype=bool)
        return jerks > self.jerk_hi


def sigma_bounds(m: Moments, k: float) -> tuple[float | None, float | None]:
    if m.count < 2 or not m.std > 0:
        return None, None
    return m.mean - k * m.std, m.mean + k * m.std


def mad_bounds(lengths: npt.NDArray[np.float64]) -> tuple[float | None, float | None, float, float]:
    if lengths.size < 2:
        return None, None, math.nan, math.nan
    median = float(np.median(lengths))
    mad = float(np.median(np.abs(lengths - median)))
    if mad == 0:
        return None, None, median, mad
    half = MAD_Z * mad / MAD_SCALE
    return median - half, median + half, median, mad


def moments_of(values: npt.NDArray[np.float64]) -> Moments:
    v = values[np.isfinite(values)]
    return Moments.of(int(v.size), float(v.sum()), float((v * v).sum()))


def baseline_of_arrays(
    dataset: str, rule: str, lengths: npt.NDArray[np.float64], jerks: npt.NDArray[np.float64]
) -> Baseline:
    """The same thresholds as `baseline`, from arrays already in memory."""
    finite = lengths[np.isfinite(lengths)]
    return baseline(dataset, rule, moments_of(lengths), moments_of(jerks), finite)


def baseline(
    dataset: str,
    rule: str,
    length: Moments,
    jerk: Moments,
    lengths: npt.NDArray[np.float64] | None = None,
) -> Baseline:
    _, jerk_hi = sigma_bounds(jerk, SIGMA_JERK)
    if rule == "mad":
        assert lengths is not None, "the MAD rule needs the lengths"
        lo, hi, median, mad = mad_bounds(lengths)
        return Baseline(dataset, rule, length, jerk, lo, hi, jerk_hi, median, mad)
    lo, hi = sigma_bounds(length, SIGMA_LENGTH)
    return Baseline(dataset, rule, length, jerk, lo, hi, jerk_hi)

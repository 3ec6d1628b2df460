"""Per-dimension moments of a stream: the one typed shape of the stored `action_moments` vector.

Each dimension keeps its own count of finite values, its mean, M2 (the sum of squared
deviations from the mean), min and max. Episodes combine exactly into dataset statistics with
Chan's parallel formula, which stays accurate where Σx² − n·μ² cancels (a σ of 1e-9 around
0.05 survives), and NaN/Inf values are left out per dimension rather than counted as zeros.
Means are computed on values scaled by their largest magnitude, so float32-max garbage cannot
overflow a sum; what cannot be represented ends up non-finite and is reported as null.

Stored layout (little-endian f64, 5·d values): count[d], mean[d], m2[d], min[d], max[d].
Episodes scored before this layout carry `action_stats` = [rows, sum[d], sumsq[d], min[d],
max[d]]; `from_legacy` reads those until they are re-scored.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]

NAME = "action_moments"
LEGACY_NAME = "action_stats"


@dataclass(frozen=True)
class DimMoments:
    count: F64
    mean: F64
    m2: F64
    min: F64
    max: F64

    @property
    def dims(self) -> int:
        return int(self.count.size)

    @property
    def std(self) -> F64:
        """Population σ per dimension (NaN where a dimension has no finite value)."""
        with np.errstate(all="ignore"):
            return np.where(self.count > 0, np.sqrt(np.maximum(self.m2, 0.0) / self.count), np.nan)

    @classmethod
    def of(cls, values: F64) -> DimMoments:
        """Moments of a (steps, dims) array over its finite values, per dimension."""
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 2:
            v = v.reshape(v.shape[0], -1)
        ok = np.isfinite(v)
        if v.shape[0] and ok.all():
            return cls._of_finite(v)
        count = ok.sum(axis=0).astype(np.float64)
        x = np.where(ok, v, 0.0)
        with np.errstate(all="ignore"):
            scale = np.where(count > 0, np.abs(x).max(axis=0, initial=0.0), 0.0)
            scale = np.where(scale > 0, scale, 1.0)
            mean = np.where(
                count > 0, (x / scale).sum(axis=0) / np.maximum(count, 1) * scale, np.nan
            )
            dev = np.where(ok, (x - mean) / scale, 0.0)
            m2 = (dev * dev).sum(axis=0) * scale * scale
            lo = np.where(count > 0, np.where(ok, v, np.inf).min(axis=0, initial=np.inf), np.nan)
            hi = np.where(count > 0, np.where(ok, v, -np.inf).max(axis=0, initial=-np.inf), np.nan)
        return cls(count, mean, np.where(count > 0, m2, np.nan), lo, hi)

    @classmethod
    def _of_finite(cls, v: F64) -> DimMoments:
        """`of` where every value is finite (the usual case): the same arithmetic without the
        masks, so the same numbers."""
        n = float(v.shape[0])
        with np.errstate(all="ignore"):
            scale = np.abs(v).max(axis=0)
            scale = np.where(scale > 0, scale, 1.0)
            mean = (v / scale).sum(axis=0) / n * scale
            dev = (v - mean) / scale
            m2 = (dev * dev).sum(axis=0) * scale * scale
        return cls(np.full(v.shape[1], n), mean, m2, v.min(axis=0), v.max(axis=0))

    def encode(self) -> list[float]:
        parts = np.concatenate([self.count, self.mean, self.m2, self.min, self.max])
        return [float(x) for x in parts]

    @classmethod
    def decode(cls, vec: F64) -> DimMoments:
        rows = np.asarray(vec, dtype=np.float64).reshape(5, -1)
        return cls(*(rows[i].copy() for i in range(5)))

    @classmethod
    def from_legacy(cls, vec: F64) -> DimMoments:
        """The pre-moments `action_stats` layout: NaN rows were counted as zeros there."""
        v = np.asarray(vec, dtype=np.float64)
        d = (v.size - 1) // 4
        n = float(v[0])
        total, total_sq = v[1 : 1 + d], v[1 + d : 1 + 2 * d]
        with np.errstate(all="ignore"):
            mean = total / n if n else np.full(d, np.nan)
            m2 = np.maximum(total_sq - n * mean * mean, 0.0)
        return cls(np.full(d, n), mean, m2, v[1 + 2 * d : 1 + 3 * d], v[1 + 3 * d :])


def encoded_width(dims: int) -> int:
    return 5 * dims


def stacked(rows: Sequence[F64], legacy: Sequence[F64] = ()) -> F64:
    """Encoded moments of many episodes as one (k, 5d) array, legacy rows converted; rows of
    a width other than the most common one are left out (another robot's actions)."""
    all_rows = [np.asarray(r, dtype=np.float64) for r in rows]
    all_rows += [np.asarray(DimMoments.from_legacy(r).encode()) for r in legacy if r.size >= 5]
    all_rows = [r for r in all_rows if r.size and r.size % 5 == 0]
    if not all_rows:
        return np.empty((0, 0))
    widths = np.array([r.size for r in all_rows])
    common = int(np.bincount(widths).argmax())
    return np.stack([r for r in all_rows if r.size == common])


def combine(rows: F64) -> DimMoments | None:
    """Exact dataset moments from (k, 5d) per-episode moments (Chan et al.)."""
    if rows.size == 0:
        return None
    d = rows.shape[1] // 5
    count, mean, m2 = rows[:, :d], rows[:, d : 2 * d], rows[:, 2 * d : 3 * d]
    lo, hi = rows[:, 3 * d : 4 * d], rows[:, 4 * d :]
    has = count > 0
    n = np.where(has, count, 0.0).sum(axis=0)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN dimension is NaN
        # Weighted mean of the episode means, scaled like DimMoments.of so it cannot overflow.
        scale = np.nanmax(np.where(has, np.abs(mean), np.nan), axis=0)
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
        total = np.where(has, count * (mean / scale), 0.0).sum(axis=0)
        grand = np.where(n > 0, total / np.maximum(n, 1) * scale, np.nan)
        spread = np.where(has, count * ((mean - grand) / scale) ** 2, 0.0).sum(axis=0)
        m2_all = np.where(has, m2, 0.0).sum(axis=0) + spread * scale * scale
        return DimMoments(
            n,
            grand,
            np.where(n > 0, m2_all, np.nan),
            np.nanmin(np.where(has, lo, np.nan), axis=0),
            np.nanmax(np.where(has, hi, np.nan), axis=0),
        )

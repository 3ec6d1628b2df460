"""What the episode page plots: downsampled streams and the positions of jerk, gaps and NaNs.

Pure numpy over one decoded stream. Downsampling keeps each bucket's minimum and maximum per
dimension (an envelope), so a spike survives even when 100,000 steps become 1,000 points; the
marked positions (non-finite steps, gaps, jerk hot spots) are always at full resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from service.scoring.metrics import continuous

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

# A step whose clock interval exceeds this many times the median interval is a gap.
GAP_FACTOR = 3.0
# A step whose jerk exceeds the episode's mean by this many standard deviations is a hot spot.
HOTSPOT_SIGMAS = 3.0
MAX_MARKS = 200


@dataclass(frozen=True)
class Series:
    t: list[float]  # seconds from the episode's first message
    values: list[list[float | None]]  # per dimension; None where the value is NaN/Inf
    steps: int  # full-resolution length
    downsampled: bool
    nonfinite: list[float]  # times of steps holding a NaN/Inf (first MAX_MARKS)
    gaps: list[tuple[float, float]]  # [start, end] of clock gaps
    hotspots: list[float]  # times of jerk hot spots (actions only)


def envelope(t: F64, values: F64, points: int) -> tuple[F64, F64]:
    """Thin (n, d) values to about `points` rows: each bucket's min and max per dimension.

    Every bucket becomes two rows, at its first and last time; the first row holds the
    minimum, the second the maximum. NaNs are ignored inside a bucket unless all are NaN.
    """
    n = t.shape[0]
    if n <= points or points < 2:
        return t, values
    buckets = max(1, points // 2)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    starts, ends = edges[:-1], edges[1:] - 1
    keep = ends >= starts
    starts, ends = starts[keep], ends[keep]
    finite = np.where(np.isfinite(values), values, np.nan)
    with np.errstate(all="ignore"):
        lo = np.fmin.reduceat(finite, starts, axis=0)
        hi = np.fmax.reduceat(finite, starts, axis=0)
    out_t = np.empty(2 * starts.size)
    out_t[0::2], out_t[1::2] = t[starts], t[ends]
    out_v = np.empty((2 * starts.size, values.shape[1]))
    out_v[0::2], out_v[1::2] = lo, hi
    return out_t, out_v


def gaps(t_ns: I64, factor: float = GAP_FACTOR) -> list[tuple[float, float]]:
    if t_ns.shape[0] < 3:
        return []
    dt = np.diff(t_ns)
    median = float(np.median(dt))
    if median <= 0:
        return []
    at = np.flatnonzero(dt > factor * median)[:MAX_MARKS]
    rel = (t_ns - t_ns[0]) / 1e9
    return [(float(rel[i]), float(rel[i + 1])) for i in at]


def jerk_steps(actions: F64) -> F64:
    """Per-step jerk: mean |third difference| across dimensions (the course's, unaveraged)."""
    if actions.shape[0] < 4:
        return np.zeros(0)
    with np.errstate(invalid="ignore"):
        out: F64 = np.mean(np.abs(np.diff(actions, n=3, axis=0)), axis=1)
    return out


def hotspots(actions: F64, t_ns: I64, sigmas: float = HOTSPOT_SIGMAS) -> list[float]:
    j = jerk_steps(continuous(actions))  # a gripper's switches are not jerks
    ok = np.isfinite(j)
    if ok.sum() < 2:
        return []
    mean, std = float(j[ok].mean()), float(j[ok].std())
    if std == 0:
        return []
    # The third difference at i spans steps i..i+3; mark its middle.
    at = np.flatnonzero(ok & (j > mean + sigmas * std))[:MAX_MARKS] + 2
    rel = (t_ns - t_ns[0]) / 1e9
    return [float(rel[i]) for i in at]


def series(t_ns: I64, values: F64, points: int, *, actions: bool) -> Series:
    n = int(t_ns.shape[0])
    if n == 0:
        return Series([], [], 0, False, [], [], [])
    values = values.reshape(n, -1)
    rel = (t_ns - t_ns[0]).astype(np.float64) / 1e9
    bad = np.flatnonzero(~np.isfinite(values).all(axis=1))[:MAX_MARKS]
    thin_t, thin_v = envelope(rel, values, points)
    columns = [[float(x) if np.isfinite(x) else None for x in col] for col in thin_v.T]
    return Series(
        t=[float(x) for x in thin_t],
        values=columns,
        steps=n,
        downsampled=thin_t.shape[0] != n,
        nonfinite=[float(rel[i]) for i in bad],
        gaps=gaps(t_ns),
        hotspots=hotspots(values, t_ns) if actions else [],
    )

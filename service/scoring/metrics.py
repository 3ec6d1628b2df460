"""Per-episode metrics: pure, vectorised numpy over one stream's (log_time_ns, values).

No loop runs over time steps. Every function takes plain arrays, so the course formulas can be
checked on hand-made inputs (tests/test_metrics.py) and reused by any scorer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Timing:
    length: int
    duration_s: float  # of the clock's main run (stray stamps left out)
    rate_hz: float | None  # (n - 1) / duration over the main run
    jitter: float | None  # std(dt) / mean(dt): 0 for a perfect clock
    max_gap_s: float | None
    max_gap_at_s: float | None  # offset of the gap's start from the main run's first message
    duplicate_stamps: int
    median_dt_s: float | None = None
    stray_stamps: int = 0  # messages outside the main run (a clock that jumped)
    clock_jump_s: float = 0.0  # the largest jump between the main run and a stray message
    start_ns: int | None = None  # the main run's first and last stamps
    end_ns: int | None = None


def clock_run(t_ns: I64, jump_s: float) -> tuple[int, int]:
    """[lo, hi) of the longest run of sorted stamps with no step above `jump_s`: the stream's
    real clock when a stale or future stamp (t = 0, a clock reset) sits at either end."""
    n = int(t_ns.shape[0])
    if n < 2:
        return 0, n
    return _main_run(np.diff(t_ns), n, jump_s)


def _main_run(steps: I64, n: int, jump_s: float) -> tuple[int, int]:
    cuts = np.flatnonzero(steps > jump_s * 1e9) + 1
    if cuts.size == 0:
        return 0, n
    edges = np.concatenate(([0], cuts, [n]))
    k = int(np.argmax(np.diff(edges)))
    return int(edges[k]), int(edges[k + 1])


def median(x: F64) -> float:
    """np.median of a NaN-free vector, the same number: a partition, without its overhead."""
    return float(row_medians(x[None, :])[0])


def row_medians(x: F64) -> F64:
    """np.median along axis 1 of a NaN-free array, the same numbers."""
    n = x.shape[1]
    k = n // 2
    if n % 2:
        out: F64 = np.partition(x, k, axis=1)[:, k]
        return out
    part = np.partition(x, [k - 1, k], axis=1)
    return (part[:, k - 1] + part[:, k]) / 2


def timing(t_ns: I64, jump_s: float = math.inf) -> Timing:
    n = int(t_ns.shape[0])
    if n == 0:
        return Timing(0, 0.0, None, None, None, None, 0)
    steps = np.diff(t_ns)  # one difference, shared by the run, the intervals and the jump
    lo, hi = _main_run(steps, n, jump_s) if n > 1 else (0, n)
    stray = n - (hi - lo)
    jump = 0.0
    if stray:
        seconds = steps.astype(np.float64) / 1e9
        jump = float(seconds[seconds > jump_s].max())
    core = t_ns[lo:hi]
    m = int(core.shape[0])
    duration = float(core[-1] - core[0]) / 1e9
    first, last = int(core[0]), int(core[-1])
    if m < 2:
        return Timing(n, duration, None, None, None, None, 0, None, stray, jump, first, last)
    dt = steps[lo : hi - 1].astype(np.float64) / 1e9
    gap = int(np.argmax(dt))
    mean = float(dt.mean())
    dev = dt - mean
    std = math.sqrt(float((dev * dev).sum()) / dt.size)  # dt.std(), without its overhead
    return Timing(
        length=n,
        duration_s=duration,
        rate_hz=(m - 1) / duration if duration > 0 else None,
        jitter=std / mean if mean > 0 else None,
        max_gap_s=float(dt[gap]),
        max_gap_at_s=float(core[gap] - core[0]) / 1e9,
        duplicate_stamps=int(np.count_nonzero(dt == 0)),
        median_dt_s=median(dt),
        stray_stamps=stray,
        clock_jump_s=jump,
        start_ns=first,
        end_ns=last,
    )


@dataclass(frozen=True)
class NonFinite:
    count: int  # number of non-finite values
    rows: int  # number of time steps with at least one
    first_row: int | None


def nonfinite(values: F64) -> NonFinite:
    bad = ~np.isfinite(values)
    if not bad.any():
        return NonFinite(0, 0, None)
    rows = np.flatnonzero(bad.any(axis=1)) if values.ndim == 2 else np.flatnonzero(bad)
    return NonFinite(int(bad.sum()), int(rows.size), int(rows[0]) if rows.size else None)


def _dims_first(values: F64) -> F64:
    """(dims, steps), contiguous: reductions over steps then run along memory. Free for the
    column-major arrays the core scorer passes; a copy otherwise."""
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).T)


DISCRETE_VALUES = 3  # a dimension taking at most this many values is a switch, not a motion


def discrete_dims(values: F64) -> npt.NDArray[np.bool_]:
    """Per dimension, whether it takes 2 to DISCRETE_VALUES distinct finite values over the
    episode: a gripper opened and closed, a mode switch, a button. Its third difference is a
    spike at every switch, which says nothing about how smooth the motion was. A constant
    dimension is not one (its jerk is 0 either way). Three passes of comparisons over the
    array: no sort."""
    v = np.asarray(values, dtype=np.float64).reshape(values.shape[0], -1)
    out = np.zeros(v.shape[1], dtype=bool)
    # A dimension with more distinct values among a few rows than a switch has over all of
    # them is no switch: in a motion that is every dimension, and the passes are skipped.
    probe = v[:: max(1, v.shape[0] // _PROBE_ROWS)][:_PROBE_ROWS]
    probe = np.sort(np.where(np.isfinite(probe), probe, np.nan), axis=0)  # finite values count
    with np.errstate(invalid="ignore"):
        seen = 1 + (np.diff(probe, axis=0) > 0).sum(axis=0)  # NaN sorts last, compares False
    maybe = np.flatnonzero(seen <= DISCRETE_VALUES)
    if maybe.size == 0:
        return out
    v = v[:, maybe]
    left = np.isfinite(v)
    distinct = np.zeros(v.shape[1], dtype=np.int64)
    for _ in range(DISCRETE_VALUES + 1):
        has = left.any(axis=0)
        if not has.any():
            break
        distinct += has
        first = np.where(has, v[left.argmax(axis=0), np.arange(v.shape[1])], np.nan)
        left &= v != first
    out[maybe] = (distinct >= 2) & (distinct <= DISCRETE_VALUES)
    return out


_PROBE_ROWS = 16


def continuous(values: F64, switches: npt.NDArray[np.bool_] | None = None) -> F64:
    """The dimensions that are not `discrete_dims` (`switches`, where known); all of them
    where every one is."""
    keep = ~(discrete_dims(values) if switches is None else switches)
    return values if keep.all() or not keep.any() else values[:, keep]


def jerk_per_step(actions: F64) -> float:
    """The course's smoothness: mean |third difference| per step, 0 below 4 steps."""
    if actions.shape[0] < 4:
        return 0.0
    with np.errstate(all="ignore"):  # absurd values overflow to inf: judged as out of range
        return float(np.mean(np.abs(np.diff(_dims_first(actions), n=3, axis=1))))


JERK_STEP_S = 0.05  # the time step jerk is measured over (a 20 Hz grid)
JERK_RUN_GAP_S = 1.0  # a pause that long splits the stream into runs measured apart


def jerk_per_second(actions: F64, t_ns: I64) -> float | None:
    """Mean |d³a/dt³| on one time scale whatever the control rate: the actions are read off
    their real timestamps onto a grid of JERK_STEP_S (or the median step, where slower) and
    differenced there.

    Per step, sensor noise σ gives a third difference of about 4.5σ, and over the step h a
    jerk of 4.5σ/h³: the same noise at 60 Hz read 8 times as jerky as at 30 Hz, at 1 kHz
    37,000 times, so the faster episodes of a dataset whose driver changed rate were its
    jerk outliers. On a fixed grid the noise weighs the same at every rate, and a smooth
    motion's jerk is what it is. Irregular sampling does not fake smoothness either: the
    grid is laid on the real times (a repeated or out-of-order timestamp is dropped)."""
    if actions.shape[0] < 4:
        return None
    t = (t_ns - t_ns[0]).astype(np.float64) / 1e9
    a = _dims_first(actions)
    if not (np.diff(t) > 0).all():
        t, first = np.unique(t, return_index=True)
        a = a[:, first]
    if t.size < 4:
        return None
    dt = np.diff(t)
    median = float(np.partition(dt, dt.size // 2)[dt.size // 2])
    # Read within runs without a long pause: not across a dropout (a gap is its own flag)
    # nor a stray stamp years away. A bursty stream (five messages at once every 100 ms) is
    # read as it was logged.
    cuts = (np.flatnonzero(dt > max(10 * median, JERK_RUN_GAP_S)) + 1).tolist()
    runs = list(zip([0, *cuts], [*cuts, t.size], strict=True))
    spans = sum(float(t[hi - 1] - t[lo]) for lo, hi in runs)
    # The grid is at most 4 points a sample, whatever the stamps (hostile ones included).
    step = max(JERK_STEP_S, median, spans / (4 * t.size))
    parts: list[F64] = []
    for lo, hi in runs:
        k = int((t[hi - 1] - t[lo]) / step) + 1
        if hi - lo >= 4 and k >= 4:
            grid = t[lo] + step * np.arange(k)
            with np.errstate(all="ignore"):
                parts.append(np.diff(_cubic_at(t[lo:hi], a[:, lo:hi], grid), n=3, axis=1))
    if not parts:
        return None
    d3 = (np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]) / step**3
    finite = np.isfinite(d3).all(axis=0)
    if not finite.any():
        return None
    with np.errstate(all="ignore"):
        value = float(np.mean(np.abs(d3 if finite.all() else d3[:, finite])))
    return value if math.isfinite(value) else None


def _cubic_at(t: F64, a: F64, x: F64) -> F64:
    """a (dims, steps) at times `x`, each from the cubic through the 4 samples around it:
    a straight line between samples puts a kink at every one, which is jerk the motion does
    not have (a sine read at 30 Hz onto a 20 Hz grid came out 4 times as jerky)."""
    start = np.searchsorted(t, x, side="right") - 2
    np.maximum(start, 0, out=start)
    np.minimum(start, t.size - 4, out=start)
    t0, t1, t2, t3 = (np.take(t, start + j) for j in range(4))
    # Lagrange weights w_j = Π_{i≠j} (x - t_i) / (t_j - t_i), with the shared products once.
    d0, d1, d2, d3 = x - t0, x - t1, x - t2, x - t3
    p01, p23 = d0 * d1, d2 * d3
    h01, h02, h03, h12, h13, h23 = t1 - t0, t2 - t0, t3 - t0, t2 - t1, t3 - t1, t3 - t2
    weights = (
        d1 * p23 / -(h01 * h02 * h03),
        d0 * p23 / (h01 * h12 * h13),
        p01 * d3 / -(h02 * h12 * h23),
        p01 * d2 / (h03 * h13 * h23),
    )
    out = weights[0] * np.take(a, start, axis=1)
    for j in (1, 2, 3):
        out += weights[j] * np.take(a, start + j, axis=1)
    return out


@dataclass(frozen=True)
class OutOfRange:
    count: int  # values beyond the limit
    worst: float  # the value furthest beyond it
    dim: int  # its dimension
    limit: float  # the limit it broke (|value| or the widened bound)


def out_of_range(
    values: F64,
    max_abs: float | None,
    low: F64 | None = None,
    high: F64 | None = None,
    margin: float = 0.5,
) -> OutOfRange | None:
    """Finite values beyond `max_abs`, or beyond declared bounds widened by `margin` × range;
    None when every value is within. NaN/Inf are the NaN check's business."""
    if values.size == 0 or values.ndim != 2:
        return None
    if low is None or high is None:
        if max_abs is None:
            return None
        with np.errstate(all="ignore"):
            if not (np.abs(values) > max_abs).any():
                return None  # nothing beyond the limit (NaN compares False; Inf goes below)
    v = np.where(np.isfinite(values), values, 0.0)
    with np.errstate(all="ignore"):
        excess = np.zeros_like(v)
        limit = np.full(v.shape[1], np.inf)
        if max_abs is not None:
            excess = np.maximum(excess, np.abs(v) - max_abs)
            limit[:] = max_abs
        if low is not None and high is not None and low.size == v.shape[1]:
            pad = margin * (high - low)
            lo, hi = low - pad, high + pad
            beyond = np.maximum(lo - v, v - hi)
            use = beyond > excess
            excess = np.where(use, beyond, excess)
            limit = np.where(use.any(axis=0), np.maximum(np.abs(lo), np.abs(hi)), limit)
    bad = excess > 0
    if not bad.any():
        return None
    flat = int(np.argmax(excess))
    row, dim = divmod(flat, v.shape[1])
    return OutOfRange(int(bad.sum()), float(v[row, dim]), int(dim), float(limit[dim]))


def utilisation_course(lo: F64, hi: F64) -> F64:
    """The course formula, for datasets that declare no bounds: (max-min) / (2·max(|max|,|min|))."""
    with np.errstate(all="ignore"):
        return (hi - lo) / (2 * np.maximum(np.abs(hi), np.abs(lo)) + 1e-8)


def utilisation_bounds(lo: F64, hi: F64, low: F64, high: F64) -> F64:
    """Share of each declared action range the episode covers, clipped to [0, 1]."""
    span = np.where(high > low, high - low, np.nan)
    with np.errstate(all="ignore"):
        covered = np.minimum(hi, high) - np.maximum(lo, low)
        return np.clip(covered / span, 0.0, 1.0)


def longest_frozen_s(values: F64, t_ns: I64) -> tuple[float, float]:
    """(longest run in seconds during which no value changed, fraction of the stream frozen)."""
    n = values.shape[0]
    if n < 2:
        return 0.0, 0.0
    same = (np.diff(_dims_first(values), axis=1) == 0).all(axis=0)
    if not same.any():
        return 0.0, 0.0
    # Runs of consecutive unchanged steps: boundaries where `same` switches.
    padded = np.concatenate(([False], same, [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    starts, ends = edges[0::2], edges[1::2]  # step i unchanged means rows i..i+1 equal
    spans = (t_ns[ends] - t_ns[starts]).astype(np.float64) / 1e9
    total = float(t_ns[-1] - t_ns[0])
    frozen_fraction = float(spans.sum() * 1e9 / total) if total > 0 else 1.0
    return float(spans.max()), min(1.0, frozen_fraction)


@dataclass(frozen=True)
class Idle:
    head_steps: int
    tail_steps: int
    keep_start: int  # first step to keep
    keep_end: int  # one past the last step to keep


def idle_head_tail(values: F64, rel_tol: float = 0.01) -> Idle:
    """Steps at the start where no dimension has yet moved more than rel_tol of its range
    away from where it started, and at the end where none is that far from where it ends.

    Measured as distance from the first (last) pose, not step to step: at 50 Hz a joint
    sweeping its range in 3 s moves under 1 % of it per step, and at 500 Hz a tenth of that,
    so a step-to-step rule called a whole smooth demonstration idle. Sensor noise within the
    tolerance of the resting pose stays idle."""
    n = values.shape[0]
    if n < 2:
        return Idle(0, 0, 0, n)
    v = _dims_first(values)
    ok = np.isfinite(v)
    finite = v if ok.all() else np.where(ok, v, 0.0)
    span = finite.max(axis=1) - finite.min(axis=1)
    tol = np.maximum(span * rel_tol, 1e-9)
    if n >= 8:
        # Nor within 3× the sensor's noise: a dimension that barely moves (a wrist roll
        # over 0.1 rad, with 2 mrad of noise) was "away" from its rest pose by noise alone.
        # The noise from the median third difference (white noise: √20 σ), which a smooth
        # motion barely adds to.
        d3 = np.abs(np.diff(finite, n=3, axis=1))
        per_median = 3 / (0.6745 * np.sqrt(20.0))
        # A median is at most twice the mean of what is not negative: where even that is
        # within the range's tolerance, the noise cannot raise it and the sort is skipped.
        noisy = np.flatnonzero(2 * per_median * d3.mean(axis=1) > tol)
        if noisy.size:
            tol[noisy] = np.maximum(tol[noisy], per_median * row_medians(d3[noisy]))
    tol = tol[:, None]
    away = np.flatnonzero(_held((np.abs(finite - finite[:, :1]) > tol).any(axis=0)))
    if away.size == 0:
        return Idle(n, n, 0, 0)
    first = max(0, int(away[0]) - 1)  # the last row of the rest, kept as the motion's start
    from_end = _held((np.abs(finite - finite[:, -1:]) > tol).any(axis=0)[::-1])
    before_end = np.flatnonzero(from_end[::-1])
    # None at all: every pose is within the tolerance of the last one; nothing is trimmed.
    last = int(before_end[-1]) if before_end.size else n - 2
    return Idle(first, n - 2 - last, first, last + 2)


HELD_ROWS = 3  # a move away from the rest pose counts once it lasts this many rows


def _held(away: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """Rows that start a run of HELD_ROWS away from the pose: a noise spike past the
    tolerance is one row, a motion stays away."""
    if away.size < HELD_ROWS:
        return away
    run = away.copy()
    for k in range(1, HELD_ROWS):
        run[:-k] &= away[k:]
    run[away.size - HELD_ROWS + 1 :] = False
    return run


def tracking_offset(actions: F64, t_a: I64, state: F64, t_s: I64) -> float | None:
    """Mean |action − state| for absolute joint targets, each action against the latest state."""
    if actions.shape[0] == 0 or state.shape[0] == 0:
        return None
    d = min(actions.shape[1], state.shape[1])
    at = np.clip(np.searchsorted(t_s, t_a, side="right") - 1, 0, state.shape[0] - 1)
    diff = np.abs(actions[:, :d] - state[at, :d])
    return float(np.nanmean(diff)) if d else None


def fingerprint(obs: F64) -> F64 | None:
    """Start and end observation, concatenated: the course's strategy fingerprint."""
    if obs.shape[0] == 0:
        return None
    return np.concatenate([obs[0], obs[-1]])


def sample_rows(values: F64, k: int) -> F64:
    """k evenly spaced rows (all when fewer): a bounded sample for dataset distributions."""
    n = values.shape[0]
    if n <= k:
        return values
    return values[np.linspace(0, n - 1, k).round().astype(np.int64)]


PLACEHOLDER_TASKS = frozenset(
    {
        "",
        "none",
        "null",
        "n/a",
        "na",
        "todo",
        "tbd",
        "test",
        "task",
        "default",
        "demo",
        "placeholder",
        "instruction",
        "xxx",
        "-",
        "?",
        "unknown",
        "lorem ipsum",
    }
)


def instruction_problem(task: str) -> str | None:
    text = " ".join(task.split()).lower()
    if not text:
        return "empty"
    if text in PLACEHOLDER_TASKS:
        return "placeholder"
    if not any(c.isalpha() for c in text):
        return "no words"
    if len(text) < 3:
        return "too short"
    return None

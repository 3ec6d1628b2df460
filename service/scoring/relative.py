"""Relative rules: thresholds from the dataset as it is *now*, evaluated at query time.

Nothing about them is stored per episode, so they cannot go stale while episodes stream in.
As in the course's pipeline, the statistics are taken over the dataset's **baseline**: scored
episodes that pass the absolute rules (no `nan_or_inf`, `too_short`, `failed_episode` or
`out_of_range` flag), so twenty aborted 3-step uploads or one absurd value cannot widen the
bounds. With the σ rules the judged episode is **left out of its own baseline** (an outlier
inflates the σ it is judged by; with ≤ 10 episodes it could never reach 3σ otherwise).

- `length_outlier`: |length − mean| > 3σ (the course rule), or with the `mad` rule a robust
  z-score 0.6745·|length − median| / MAD > 3.5 (Iglewicz & Hoaglin); when the MAD is 0 (a
  fixed-length dataset) the mean absolute deviation stands in: |length − median| /
  (1.2533·MeanAD) > 3.5. The robust statistics include the judged episode: one point cannot
  move a median.
  An episode's length is how long its clock ran (`episodes.duration`, the `duration_s`
  metric) where every baseline episode has a clock that ran; otherwise its steps, the
  course's own measure. For one control rate the two judge alike, but a dataset whose driver
  doubled its rate, or whose robots run at 15 and 30 Hz, doubled its steps and not its
  episodes: by steps the minority rate was flagged (`tests/test_judgments.py`).
- `jerk_outlier`: time-normalised jerk (`jerk_per_s3`, from the real timestamps) > mean + 2σ,
  so a dataset that mixes 100 Hz and 10 Hz robots does not flag every slow one, and (the
  policy's `jerk_outlier_ratio`, 1.25) at least that many times the mean: where a sensor's
  noise sets every episode's jerk within a few percent, 2σ is a few percent too, and the
  course rule flagged clean episodes 6 % above the mean. Where the spread is wider than an
  eighth of the mean the floor is below mean + 2σ and changes nothing.
- `camera_missing`: the episode has fewer cameras (`episodes.cameras`, read with the row)
  than at least `CAMERA_SHARE` of the other baseline episodes: a camera that was unplugged,
  not launched or not recorded. A dataset whose robots carry different camera sets (under
  `CAMERA_SHARE` of them with more) judges nothing; episodes scored before cameras were
  counted (NULL) are left out.

A baseline of fewer than `MIN_BASELINE` other episodes judges nothing.

Every path — the episode pages, flagged queries, the dataset report and the mixing index —
calls `judge` on the same arrays, so they agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]

RELATIVE_REASONS = ("length_outlier", "jerk_outlier", "camera_missing")
# Episodes with these flags are outside the baseline the relative rules are computed over.
ABSOLUTE_REASONS = (
    "nan_or_inf",
    "too_short",
    "failed_episode",
    "out_of_range",
    "dimension_mismatch",
)
JERK_METRIC = "jerk_per_s3"
CAMERA_METRIC = "camera_count"
CAMERA_SHARE = 0.8
SIGMA_LENGTH = 3.0
SIGMA_JERK = 2.0
MAD_Z = 3.5
MAD_SCALE = 0.6745
MEANAD_SCALE = 1.253314  # sqrt(pi/2): MeanAD of a normal is σ / 1.2533
MIN_BASELINE = 5


@dataclass(frozen=True)
class Judgement:
    """One dataset judged: per episode (aligned with the input arrays) whether it is an outlier
    and the bounds it was judged by (NaN where nothing could be judged)."""

    dataset: str
    rule: str
    members: int  # episodes in the baseline (a judged episode is one of them)
    length_out: B  # the bounds below are in `length_unit`
    length_lo: F64
    length_hi: F64
    jerk_out: B
    jerk_hi: F64
    length_mean: float
    length_std: float
    jerk_mean: float
    jerk_std: float
    camera_out: B = field(default_factory=lambda: np.zeros(0, dtype=bool))
    camera_share: F64 = field(default_factory=lambda: np.zeros(0))  # of others with more
    camera_others: F64 = field(default_factory=lambda: np.zeros(0))  # judged against
    # Per episode, judged among the episodes of its own task (its task's baseline is large
    # enough), and that task's baseline size, mean and σ of the lengths (NaN where not).
    by_task: B = field(default_factory=lambda: np.zeros(0, dtype=bool))
    task_members: F64 = field(default_factory=lambda: np.zeros(0))
    task_length_mean: F64 = field(default_factory=lambda: np.zeros(0))
    task_length_std: F64 = field(default_factory=lambda: np.zeros(0))
    jerk_ratio: float | None = None  # the jerk bound's floor, × the others' mean
    # Baseline episodes of a task too small to judge by, in a dataset whose other tasks are
    # judged by their own: no length or jerk judgement.
    unjudged: B = field(default_factory=lambda: np.zeros(0, dtype=bool))
    length_unit: str = "steps"  # or "s": the lengths judged were durations
    # Why the steps where durations were given: baseline episodes without a clock that ran.
    unclocked: int = 0

    def _len(self, x: float) -> str:
        return f"{x:.1f}" if self.length_unit == "steps" else f"{x:.3g} s"

    def _of_task(self, i: int | None) -> bool:
        return i is not None and self.by_task.size > i and bool(self.by_task[i])

    def length_text(self, i: int | None = None) -> str:
        if self._of_task(i):
            assert i is not None
            n = int(self.task_members[i])
            if self.rule == "mad":
                return f"robust z > {MAD_Z:g} (median/MAD) of the {n} baseline episodes of its task"
            return (
                f"3σ from the mean of the other baseline episodes of its task ({n} with it: "
                f"mean {self._len(self.task_length_mean[i])}, "
                f"σ {self._len(self.task_length_std[i])})"
            )
        if self.rule == "mad":
            return f"robust z > {MAD_Z:g} (median/MAD) of {self.members} baseline episodes"
        return (
            f"3σ from the mean of the {self.members - 1} other baseline episodes "
            f"(mean {self._len(self.length_mean)}, σ {self._len(self.length_std)} with all "
            "of them)"
        )

    def length_basis(self) -> str:
        """What the length rule measured, for a flag's detail and the dataset report."""
        if self.length_unit == "s":
            return "duration"
        if self.unclocked:
            return f"steps ({self.unclocked} baseline episodes have no clock that ran)"
        return "steps"

    def camera_text(self, i: int) -> str:
        return (
            f"fewer cameras than {self.camera_share[i]:.0%} of the other "
            f"{int(self.camera_others[i])} baseline episodes"
        )

    def jerk_text(self, i: int | None = None) -> str:
        if self._of_task(i):
            assert i is not None
            return (
                f"time-normalised jerk above mean + {SIGMA_JERK:g}σ of the other "
                f"{int(self.task_members[i]) - 1} baseline episodes of its task{self._floor()}"
            )
        return (
            f"time-normalised jerk above mean + {SIGMA_JERK:g}σ of the other "
            f"{self.members - 1} baseline episodes{self._floor()}"
        )

    def _floor(self) -> str:
        return "" if self.jerk_ratio is None else f" and {self.jerk_ratio:g}× their mean"


def _mean_std(x: F64) -> tuple[float, float]:
    if x.size == 0:
        return float("nan"), float("nan")
    return float(x.mean()), float(x.std())


def _leave_one_out(values: F64, member: B) -> tuple[F64, F64, F64]:
    """(n', mean', σ') per episode over the finite member values, each member left out."""
    ok = member & np.isfinite(values)
    x = values[ok]
    n = float(x.size)
    size = values.shape[0]
    if x.size == 0:
        nan = np.full(size, np.nan)
        return np.zeros(size), nan, nan
    mean = float(x.mean())
    m2 = float(((x - mean) ** 2).sum())  # two-pass: no Σx² − nμ² cancellation
    v = np.where(ok, values, mean)
    with np.errstate(all="ignore"):
        n_out = np.where(ok, n - 1.0, n)
        mean_out = np.where(ok, (mean * n - v) / np.maximum(n_out, 1.0), mean)
        # Welford's removal: M2 without x = M2 − (x − mean)(x − mean').
        m2_out = np.where(ok, m2 - (v - mean) * (v - mean_out), m2)
        var = np.maximum(m2_out, 0.0) / np.maximum(n_out, 1.0)
        # What is left of a σ of 0 after the subtraction is rounding, not spread.
        var = np.where(var <= (1e-12 * np.abs(mean_out)) ** 2, 0.0, var)
    return n_out, mean_out, np.sqrt(var)


def _sigma(
    values: F64, member: B, k: float, two_sided: bool, ratio: float | None = None
) -> tuple[B, F64, F64]:
    """Outside mean ± k·σ of the others; `ratio`: the upper bound is at least ratio × their
    mean (values that are not negative)."""
    n_out, mean, std = _leave_one_out(values, member)
    with np.errstate(invalid="ignore"):
        lo = np.where(n_out >= MIN_BASELINE, mean - k * std, np.nan)
        upper = mean + k * std if ratio is None else np.maximum(mean + k * std, ratio * mean)
        hi = np.where(n_out >= MIN_BASELINE, upper, np.nan)
        finite = np.isfinite(values) & np.isfinite(hi)
        # Beyond the bound by more than rounding: where every other episode lasted 4.98 s, σ
        # is 0 and the mean of the others can come out one ulp off the episode's own 4.98.
        slack = 1e-9 * np.abs(mean)
        out = finite & (values > hi + slack)
        if two_sided:
            out |= finite & (values < lo - slack)
    return out, lo, hi


def _robust(values: F64, member: B) -> tuple[B, F64, F64]:
    x = values[member & np.isfinite(values)]
    size = values.shape[0]
    nan = np.full(size, np.nan)
    if x.size < MIN_BASELINE + 1:
        return np.zeros(size, dtype=bool), nan, nan
    median = float(np.median(x))
    mad = float(np.median(np.abs(x - median)))
    if mad > 0:
        half = MAD_Z * mad / MAD_SCALE
    else:
        half = MAD_Z * MEANAD_SCALE * float(np.mean(np.abs(x - median)))
    lo, hi = np.full(size, median - half), np.full(size, median + half)
    finite = np.isfinite(values)
    with np.errstate(invalid="ignore"):
        out = finite & ((values < lo) | (values > hi))
    return out, lo, hi


def _fewer_cameras(counts: F64, member: B) -> tuple[B, F64, F64]:
    """Per episode: judged to miss a camera, the share of the other counted members with more
    cameras, and how many those others are."""
    ok = member & np.isfinite(counts)
    x = np.sort(counts[ok])
    with np.errstate(invalid="ignore"):
        more = x.size - np.searchsorted(x, np.nan_to_num(counts, nan=np.inf), side="right")
    others = (x.size - ok.astype(np.int64)).astype(np.float64)
    share = np.where(others > 0, more / np.maximum(others, 1.0), 0.0)
    out = ok & (others >= MIN_BASELINE) & (share >= CAMERA_SHARE)
    return out, share, others


def _length_rule(rule: str, lengths: F64, member: B) -> tuple[B, F64, F64]:
    if rule == "mad":
        return _robust(lengths, member)
    return _sigma(lengths, member, SIGMA_LENGTH, two_sided=True)


def judge(
    dataset: str,
    rule: str,
    lengths: F64,
    jerks: F64,
    member: B,
    cameras: F64 | None = None,
    tasks: npt.NDArray[np.integer[Any]] | None = None,
    durations: F64 | None = None,
    jerk_ratio: float | None = None,
) -> Judgement:
    """Judge every episode of a dataset. `member`: in the baseline (scored, no absolute flag).
    Only members are judged: the course's pipeline applies the relative rules to what passed
    the absolute ones, and an aborted 3-step upload is `too_short`, not also an outlier.

    `tasks` (a code per episode): where the dataset holds several tasks, each episode's
    length and jerk are judged among the episodes of its own task when that task's baseline
    has more than MIN_BASELINE members — a 40 s stacking task is not a length outlier of a
    dataset of 10 s picks. Where such tasks hold most of the baseline, a task with fewer is
    not judged by those two rules; otherwise (free-form instructions) the whole dataset is
    its baseline.

    `durations` (seconds, per episode): judged in place of `lengths` where every member has
    one above 0; `lengths` stay what decides membership. `jerk_ratio`: the policy's
    `jerk_outlier_ratio` (None: mean + 2σ alone, the course's rule)."""
    lengths = np.asarray(lengths, dtype=np.float64)
    jerks = np.asarray(jerks, dtype=np.float64)
    member = np.asarray(member, dtype=bool)
    unit, unclocked = "steps", 0
    if durations is not None:
        d = np.asarray(durations, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            unclocked = int(np.count_nonzero(member & ~(d > 0)))  # NaN, 0: no clock ran
        if unclocked == 0:
            lengths, unit = d, "s"
    l_out, l_lo, l_hi = _length_rule(rule, lengths, member)
    j_out, _, j_hi = _sigma(jerks, member, SIGMA_JERK, False, jerk_ratio)
    size = lengths.shape[0]
    by_task = np.zeros(size, dtype=bool)
    t_n, t_mean, t_std = np.full(size, np.nan), np.full(size, np.nan), np.full(size, np.nan)
    if tasks is not None and size:
        codes = np.asarray(tasks)
        present = np.unique(codes[member])
        for code in present.tolist() if present.size > 1 else []:
            rows = np.flatnonzero(codes == code)
            sub = member[rows]
            if int(sub.sum()) <= MIN_BASELINE:
                continue
            o, lo, hi = _length_rule(rule, lengths[rows], sub)
            l_out[rows], l_lo[rows], l_hi[rows] = o, lo, hi
            jo, _, jh = _sigma(jerks[rows], sub, SIGMA_JERK, False, jerk_ratio)
            j_out[rows], j_hi[rows] = jo, jh
            by_task[rows] = True
            m_, s_ = _mean_std(lengths[rows][sub & np.isfinite(lengths[rows])])
            t_n[rows], t_mean[rows], t_std[rows] = float(sub.sum()), m_, s_
    # Where the tasks are categories (most baseline episodes are in a task with a baseline of
    # its own), a task with too few episodes for one is not judged at all: its peers are not
    # the dataset's other tasks, and the four demonstrations of a new 30 s task in a dataset
    # of 10 s picks were all length outliers, out of every mix until a sixth came. Where most
    # are not (free-form instructions, one per episode, a few repeated), the rest of the
    # dataset is one population, as before.
    unjudged = np.zeros(size, dtype=bool)
    if 2 * int(np.count_nonzero(by_task & member)) >= int(member.sum()) > 0:
        unjudged = member & ~by_task
        l_out[unjudged] = j_out[unjudged] = False
        l_lo[unjudged] = l_hi[unjudged] = j_hi[unjudged] = np.nan
    counts = np.full(lengths.shape, np.nan) if cameras is None else np.asarray(cameras, np.float64)
    c_out, c_share, c_others = _fewer_cameras(counts, member)
    l_out &= member
    j_out &= member
    lm, ls = _mean_std(lengths[member & np.isfinite(lengths)])
    jm, js = _mean_std(jerks[member & np.isfinite(jerks)])
    return Judgement(
        dataset,
        rule,
        int(member.sum()),
        l_out,
        l_lo,
        l_hi,
        j_out,
        j_hi,
        lm,
        ls,
        jm,
        js,
        c_out,
        c_share,
        c_others,
        by_task,
        t_n,
        t_mean,
        t_std,
        jerk_ratio,
        unjudged,
        unit,
        unclocked if unit == "steps" else 0,
    )

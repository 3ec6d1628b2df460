"""The statistics and rules behind every judgment, on hand-made arrays: overflow-safe and
finite-only moments, the relative rules' baseline, the time-normalised jerk, clusters that
mean something, and clocks judged on their own stamps."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from service.datasets.report import diversity
from service.scoring import metrics as m
from service.scoring import moments
from service.scoring.moments import DimMoments
from service.scoring.relative import judge


def test_moments_count_finite_values_per_dimension() -> None:
    a = np.ones((8, 2))
    a[:4, 1] = np.nan  # half a dimension NaN
    d = DimMoments.of(a)
    assert d.count.tolist() == [8.0, 4.0]
    assert d.mean.tolist() == [1.0, 1.0]  # not 0.5 from counting NaN rows as zeros
    combined = moments.combine(np.array([d.encode(), DimMoments.of(np.full((4, 2), 3.0)).encode()]))
    assert combined is not None
    np.testing.assert_allclose(combined.mean, [(8 + 12) / 12, (4 + 12) / 8], rtol=1e-15)


def test_moments_keep_a_tiny_sigma_that_sumsq_loses() -> None:
    rng = np.random.default_rng(0)
    parts = [0.05 + 1e-9 * rng.standard_normal((50, 1)) for _ in range(40)]
    rows = np.array([DimMoments.of(p).encode() for p in parts])
    combined = moments.combine(rows)
    assert combined is not None
    truth = np.concatenate(parts).std()
    assert abs(combined.std[0] - truth) / truth < 1e-6
    naive = np.sqrt(
        max(0.0, (np.concatenate(parts) ** 2).mean() - np.concatenate(parts).mean() ** 2)
    )
    assert abs(naive - truth) / truth > 0.01  # what Σx² − nμ² gave


def test_moments_of_absurd_values_do_not_overflow_to_nan() -> None:
    a = np.full((1500, 3), np.finfo(np.float32).max, dtype=np.float64)
    a[::2] *= -1
    d = DimMoments.of(a)
    assert np.isfinite(d.mean).all() and np.isfinite(d.std).all()
    huge = np.full((10, 1), 1e300)
    assert np.isfinite(DimMoments.of(huge).mean).all()
    found = m.out_of_range(a, 1e6)
    assert found is not None and found.count == a.size


def test_declared_bounds_with_a_margin_catch_a_unit_bug() -> None:
    a = np.zeros((10, 2))
    a[4, 1] = 57.3  # degrees logged into a radians dimension bounded by ±3.14
    low, high = np.array([-1.0, -3.14]), np.array([1.0, 3.14])
    found = m.out_of_range(a, None, low, high, margin=0.5)
    assert found is not None and found.dim == 1 and found.worst == 57.3
    assert m.out_of_range(a * 0.05, None, low, high, margin=0.5) is None


def _lengths_with_aborts() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(2)
    real = rng.normal(200, 15, 60).round()
    lengths = np.concatenate([real, np.full(20, 3.0), [330.0]])
    member = lengths > 10  # the aborted ones fail too_short, outside the baseline
    return lengths, member


def test_aborted_uploads_do_not_widen_the_length_bounds() -> None:
    lengths, member = _lengths_with_aborts()
    j = judge("d", "sigma", lengths, np.zeros_like(lengths), member)
    assert j.length_out[-1]  # the 330-step outlier is caught
    everyone = judge("d", "sigma", lengths, np.zeros_like(lengths), np.ones_like(member))
    assert not everyone.length_out[-1]  # what a baseline over every episode missed


def test_the_judged_episode_is_left_out_of_its_own_baseline() -> None:
    lengths = np.array([100, 101, 99, 100, 102, 98, 100, 101, 99, 150.0])
    j = judge("d", "sigma", lengths, np.zeros(10), np.ones(10, dtype=bool))
    assert j.length_out.tolist() == [False] * 9 + [True]
    # With itself in its baseline, a point among n = 10 can never be 3σ out.
    z = abs(150 - lengths.mean()) / lengths.std()
    assert z < 3
    # The detail counts the others: nine, not the ten with it.
    assert "mean of the 9 other baseline episodes" in j.length_text()
    assert "of the other 9 baseline episodes" in j.jerk_text()


def test_mad_rule_falls_back_to_mean_absolute_deviation_when_mad_is_zero() -> None:
    lengths = np.array([100.0] * 20 + [105.0])
    j = judge("d", "mad", lengths, np.zeros(21), np.ones(21, dtype=bool))
    assert j.length_out.tolist() == [False] * 20 + [True]


def test_a_missing_camera_is_judged_against_the_other_episodes_camera_counts() -> None:
    def missing(counts: Sequence[float], member: list[bool] | None = None) -> list[bool]:
        c = np.array(counts)
        m_ = np.ones(c.size, dtype=bool) if member is None else np.array(member)
        out: list[bool] = judge(
            "d", "sigma", np.full(c.size, 100.0), np.zeros(c.size), m_, c
        ).camera_out.tolist()
        return out

    assert missing([3, 3, 3, 3, 3, 2, 3]) == [False] * 5 + [True, False]
    assert missing([3, 3, 3, 3, 3, 0, 3, 3, 2]) == [False] * 5 + [True, False, False, True]
    # Too few others to judge by; robots with different camera sets (a third have 2).
    assert missing([3, 3, 3, 3, 2]) == [False] * 5
    assert missing([3, 3, 2, 3, 3, 2, 3, 3, 2, 3]) == [False] * 10
    # Not counted (scored before cameras were) is not judged, and not a baseline episode:
    # five others remain to judge the last one by.
    assert missing([3, 3, 3, 3, 3, np.nan, 2]) == [False] * 6 + [True]
    assert missing([3, 3, 3, 3, np.nan, np.nan, 2]) == [False] * 7
    # Only baseline members judge and are judged (a too_short upload with no camera is not).
    assert missing([3] * 6 + [0], [True] * 6 + [False]) == [False] * 7


def test_mixed_control_rates_are_judged_on_time_normalised_jerk() -> None:
    def episode(hz: float, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
        t = np.arange(0, 2 * np.pi, 1 / hz)  # the same motion, one period, at either rate
        return amplitude * np.sin(t)[:, None], (t * 1e9).astype(np.int64)

    amplitudes = np.linspace(0.9, 1.1, 25)
    eps = [episode(10 if i % 8 == 2 else 100, a) for i, a in enumerate(amplitudes)]
    slow = np.array([i % 8 == 2 for i in range(25)])
    per_step = np.array([m.jerk_per_step(a) for a, _ in eps])
    per_s3 = np.array([m.jerk_per_second(a, t) for a, t in eps], dtype=float)
    member = np.ones(len(eps), dtype=bool)
    lengths = np.full(len(eps), 500.0)
    assert judge("d", "sigma", lengths, per_step, member).jerk_out[slow].all()  # per-step: all
    assert not judge("d", "sigma", lengths, per_s3, member).jerk_out.any()


def test_a_driver_that_doubled_its_rate_does_not_make_jerk_outliers() -> None:
    """12 episodes at 30 Hz, then 4 at 60 Hz after a driver update, each with the encoder's
    noise and the operator's own pace: read per sample, the noise made the 60 Hz episodes
    8 times as jerky (1,480-1,590 against 180-210 here), and they were the dataset's jerk
    outliers."""
    rng = np.random.default_rng(7)
    jerks = []
    for i in range(16):
        hz = 30 if i < 12 else 60
        t = np.arange(0, 10, 1 / hz)
        pace = rng.uniform(0.8, 1.25)
        a = np.sin(t * pace)[:, None] * rng.uniform(0.7, 1.3) + rng.normal(0, 2e-3, (t.size, 1))
        jerks.append(m.jerk_per_second(a, (t * 1e9).astype(np.int64)))
    values = np.array(jerks, dtype=float)
    j = judge("d", "sigma", np.full(16, 300.0), values, np.ones(16, dtype=bool))
    assert 0.8 < values[12:].mean() / values[:12].mean() < 1.25  # one scale
    # The 2σ rule on a tight population flags its tail by chance (one episode here; either
    # rate can hold it); per sample it flagged two of the four 60 Hz episodes, none at 30 Hz.
    assert j.jerk_out[12:].sum() <= 1


def test_a_minority_control_rate_is_not_a_length_outlier() -> None:
    """14 demonstrations of ~10 s at 30 Hz and 2 after a driver update at 60 Hz: by steps the
    two were 3.7σ out and left every mix; by how long they ran they are the dataset's own.
    An episode that ran twice as long is still found, at either rate."""
    rng = np.random.default_rng(11)
    seconds = rng.normal(10, 0.6, 17)
    seconds[16] = 20.0  # left recording
    hz = np.array([30] * 14 + [60, 60, 30], dtype=float)
    steps = np.round(seconds * hz)
    member = np.ones(17, dtype=bool)
    by_steps = judge("d", "sigma", steps[:16], np.zeros(16), member[:16])
    assert by_steps.length_out[14:].all() and by_steps.length_unit == "steps"
    j = judge("d", "sigma", steps, np.zeros(17), member, durations=seconds)
    assert j.length_unit == "s" and j.length_basis() == "duration"
    assert j.length_out.tolist() == [False] * 16 + [True]
    assert j.length_text().endswith("(mean 10.7 s, σ 2.38 s with all of them)")
    fast_long = seconds.copy()
    fast_long[[15, 16]] = [20.0, 10.0]  # now a 60 Hz episode is the one left recording
    assert judge("d", "mad", steps, np.zeros(17), member, durations=fast_long).length_out[15]


def test_episodes_that_all_last_alike_are_not_outliers_by_rounding() -> None:
    """σ 0: the mean of the others is the episode's own value give or take an ulp."""
    for value in (4.98, 0.1 * 3, 1e-7 * 3, 123456.789):
        x = np.full(14, value)
        j = judge("d", "sigma", x, x, np.ones(14, dtype=bool), durations=x)
        assert not j.length_out.any() and not j.jerk_out.any(), value


def test_an_episode_without_a_clock_makes_its_dataset_judge_steps() -> None:
    """A converter that stamped every message alike: duration 0 says nothing of its length,
    and one such baseline episode would be 10σ out. The dataset judges steps and says why;
    an unclocked episode outside the baseline (too_short) changes nothing."""
    steps = np.array([300.0] * 8 + [310.0, 600.0])
    seconds = steps / 30
    seconds[3] = 0.0
    member = np.ones(10, dtype=bool)
    j = judge("d", "sigma", steps, np.zeros(10), member, durations=seconds)
    assert j.length_unit == "steps" and j.unclocked == 1
    assert j.length_basis() == "steps (1 baseline episodes have no clock that ran)"
    assert j.length_out.tolist() == [False] * 9 + [True]
    seconds[3] = np.nan
    member[3] = False
    assert judge("d", "sigma", steps, np.zeros(10), member, durations=seconds).length_unit == "s"


def test_a_tight_dataset_has_no_jerk_outlier_a_few_percent_above_its_mean() -> None:
    """Where a sensor's noise sets every episode's jerk (5.2-5.8 in a user check of 15 clean
    reaches), 2σ is 6 % of the mean and the course rule flagged two clean episodes; the
    policy's floor (1.25× the others' mean) keeps them. A shaky episode is still found, and
    a wide dataset is judged by mean + 2σ alone."""
    rng = np.random.default_rng(2)
    tight = rng.normal(5.5, 0.15, 15)
    tight[3] = tight.max() + 0.4  # 2σ+ above, 10 % above the mean
    member = np.ones(16, dtype=bool)
    lengths = np.full(16, 300.0)
    course = judge("d", "sigma", lengths[:15], tight, member[:15])
    assert course.jerk_out[3]
    floored = judge("d", "sigma", lengths[:15], tight, member[:15], jerk_ratio=1.25)
    assert not floored.jerk_out.any()
    assert floored.jerk_hi[3] == pytest.approx(1.25 * np.delete(tight, 3).mean())
    assert floored.jerk_text().endswith("baseline episodes and 1.25× their mean")
    shaky = np.append(tight, 14.0)
    assert judge("d", "sigma", lengths, shaky, member, jerk_ratio=1.25).jerk_out.tolist() == (
        [False] * 15 + [True]
    )
    wide = rng.gamma(4.0, 1.5, 40)  # operators' own pace: σ is half the mean
    a = judge("d", "sigma", np.full(40, 300.0), wide, np.ones(40, dtype=bool))
    b = judge("d", "sigma", np.full(40, 300.0), wide, np.ones(40, dtype=bool), jerk_ratio=1.25)
    assert a.jerk_out.any() and (a.jerk_out == b.jerk_out).all()


def test_a_new_task_of_a_few_demonstrations_is_not_judged_by_the_others() -> None:
    """Four demonstrations of a new 30 s task in a dataset of 40 picks of 10 s: judged with
    the picks, all four were length outliers and left every mix until a sixth came. Free-form
    instructions (a task per episode) are one population, as before."""
    rng = np.random.default_rng(8)
    seconds = np.concatenate([rng.normal(10, 1, 40), rng.normal(30, 2, 4), [16.0]])
    tasks = np.array([0] * 40 + [1] * 4 + [0])
    member = np.ones(45, dtype=bool)
    pooled = judge("d", "sigma", seconds, np.ones(45), member)
    assert pooled.length_out[40:44].all() and not pooled.length_out[44]
    j = judge("d", "sigma", seconds, np.ones(45), member, tasks=tasks)
    assert not j.length_out[40:44].any() and j.unjudged[40:44].all()
    assert j.length_out[44]  # a pick left recording, hidden in the pooled σ, is found
    free = judge("d", "sigma", seconds, np.ones(45), member, tasks=np.arange(45))
    assert (free.length_out == pooled.length_out).all() and not free.unjudged.any()
    # One instruction repeated 8 times among 37 unique ones: still mostly free-form.
    some = np.arange(45)
    some[:8] = 0
    mostly = judge("d", "sigma", seconds, np.ones(45), member, tasks=some)
    assert mostly.by_task[:8].all() and not mostly.unjudged.any()
    assert (mostly.length_out[8:] == pooled.length_out[8:]).all()


def test_noise_is_one_cluster_and_separate_strategies_are_several() -> None:
    rng = np.random.default_rng(4)
    noise = rng.standard_normal((40, 6))
    assert diversity(noise)["clusters"] == 1
    blobs = np.concatenate([rng.normal(0, 0.1, (20, 6)), rng.normal(5, 0.1, (20, 6))])
    d = diversity(blobs)
    assert d["clusters"] == 2 and d["silhouette"] > 0.8


def test_one_nan_fingerprint_costs_its_row_only() -> None:
    rng = np.random.default_rng(5)
    fps = rng.standard_normal((10, 4))
    fps[3, 0] = np.nan
    d = diversity(fps)
    assert d["sample_size"] == 9 and d["mean"] is not None


def test_a_dropout_and_a_stale_stamp_are_measured_on_the_streams_own_clock() -> None:
    t = np.arange(0, 500) * 20_000_000 + 1_718_000_000 * 10**9  # 50 Hz, 2024
    gap = np.concatenate([t[:200], t[250:]])  # 50 messages missing: a 1 s dropout
    timing = m.timing(gap, jump_s=60)
    assert timing.max_gap_s is not None and abs(timing.max_gap_s - 1.02) < 1e-9
    assert timing.median_dt_s == 0.02
    stale = np.concatenate([[0], t])  # one message stamped t = 0
    timing = m.timing(stale, jump_s=60)
    assert timing.stray_stamps == 1 and abs(timing.duration_s - 9.98) < 1e-9
    assert timing.clock_jump_s > 1e9  # the 55 years, reported, not measured as duration


def test_each_task_is_judged_among_its_own_episodes() -> None:
    rng = np.random.default_rng(2)
    lengths = np.concatenate([rng.normal(100, 3, 40), rng.normal(400, 10, 6), [900.0, 130.0]])
    tasks = np.array([0] * 40 + [1] * 6 + [2, 0])
    jerks = np.ones(lengths.size)
    member = np.ones(lengths.size, dtype=bool)
    pooled = judge("d", "mad", lengths, jerks, member)
    assert pooled.length_out[40:46].all()  # one population: the six stackings are outliers
    j = judge("d", "mad", lengths, jerks, member, tasks=tasks)
    assert not j.length_out[40:46].any() and j.by_task[40:46].all()
    assert j.length_out[47]  # a pick far beyond its task's
    assert "of its task" in j.length_text(47) and "of its task" not in j.length_text(46)
    # A task of one episode has no baseline of its own, and the dataset's other tasks are not
    # its peers: not judged (pooled, its 900 steps were an outlier).
    assert pooled.length_out[46] and not j.length_out[46] and np.isnan(j.length_hi[46])
    assert j.unjudged.tolist() == [False] * 46 + [True, False]
    # One task throughout: the same judgement as without tasks.
    same = judge("d", "mad", lengths, jerks, member, tasks=np.zeros(lengths.size, int))
    np.testing.assert_array_equal(same.length_out, pooled.length_out)
    assert not same.by_task.any()

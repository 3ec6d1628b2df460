"""Golden values of every metric on small hand-made arrays, against the course formulas."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from service.datasets.report import ReportInput, build_report
from service.scoring import metrics as m
from service.scoring.moments import DimMoments


def course_smoothness(actions: np.ndarray) -> float:
    """DataQualityPipeline.compute_smoothness, as the course wrote it."""
    if len(actions) < 4:
        return 0.0
    velocity = np.diff(actions, axis=0)
    acceleration = np.diff(velocity, axis=0)
    jerk = np.diff(acceleration, axis=0)
    return float(np.mean(np.abs(jerk)))


def ns(seconds: npt.ArrayLike) -> np.ndarray:
    return np.round(np.asarray(seconds) * 1e9).astype(np.int64)


def test_jerk_per_step_is_the_course_formula() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 3, 4, 5, 50):
        a = rng.normal(size=(n, 4))
        assert m.jerk_per_step(a) == pytest.approx(course_smoothness(a))
    assert m.jerk_per_step(np.array([[0.0], [1.0], [8.0], [27.0]])) == 6.0  # x = k³


def test_time_normalised_jerk_uses_the_real_clock() -> None:
    # x(t) = t³ has a third derivative of exactly 6 everywhere; the cubic through every four
    # samples is exact for it, so irregular sampling must still give 6.
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.55, 0.6, 0.9])
    a = (t**3)[:, None]
    assert m.jerk_per_second(a, ns(t)) == pytest.approx(6.0, rel=1e-6)
    # A stray stamp years away or a dropout is not read across; fewer than 4 steps is None.
    stray = ns(np.arange(40) * 0.02)
    stray[0] = -(10**18)
    assert m.jerk_per_second(np.power(np.arange(40) * 0.02, 3.0)[:, None], stray) == pytest.approx(
        6.0
    )
    assert m.jerk_per_second(a[:3], ns(t[:3])) is None


@pytest.mark.parametrize("hz", [25, 30, 50, 60, 125, 1000])
def test_time_normalised_jerk_is_one_scale_at_every_control_rate(hz: int) -> None:
    """The same motion with the same sensor noise reads the same at any rate from 20 Hz. Per
    step, noise σ is a jerk of ~4.5σ·hz³: 60 Hz read 8 times as jerky as 30 Hz."""
    t = np.arange(0, 10, 1 / hz)
    clean = np.sin(t)[:, None] * np.ones((1, 3))
    noisy = clean + np.random.default_rng(hz).normal(0, 1e-3, clean.shape)
    # A sine's mean |third derivative| over 10 s: (2/π)·(1 - cos 10 + ...) ≈ 0.650.
    assert m.jerk_per_second(clean, ns(t)) == pytest.approx(0.650, rel=0.01)
    assert 22 < (m.jerk_per_second(noisy, ns(t)) or 0) < 32  # at 30 Hz this was 96, at 1 kHz 3.6e6


def test_timing_rate_jitter_and_gaps() -> None:
    t = ns([0.0, 0.02, 0.04, 0.06, 0.5, 0.52])
    timing = m.timing(t)
    assert timing.length == 6 and timing.duration_s == pytest.approx(0.52)
    assert timing.rate_hz == pytest.approx(5 / 0.52)
    assert timing.max_gap_s == pytest.approx(0.44) and timing.max_gap_at_s == pytest.approx(0.06)
    assert m.timing(ns(np.arange(10) * 0.02)).jitter == pytest.approx(0.0, abs=1e-9)
    assert m.timing(np.array([], dtype=np.int64)).length == 0
    assert m.timing(ns([0.0, 0.0, 0.1])).duplicate_stamps == 1


def test_nonfinite_counts_and_positions() -> None:
    a = np.zeros((6, 3))
    a[2, 1] = np.nan
    a[4, 0] = np.inf
    a[4, 2] = -np.inf
    bad = m.nonfinite(a)
    assert (bad.count, bad.rows, bad.first_row) == (3, 2, 2)
    assert m.nonfinite(np.ones((3, 2))).first_row is None


def test_range_utilisation_course_formula_and_bounds() -> None:
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([0.5, 0.0, 4.0])
    course = m.utilisation_course(lo, hi)
    # The course's (max-min) / (2·max(|max|,|min|) + 1e-8).
    expected = (hi - lo) / (2 * np.maximum(np.abs(hi), np.abs(lo)) + 1e-8)
    np.testing.assert_allclose(course, expected)
    assert course[0] == pytest.approx(0.75)
    bounded = m.utilisation_bounds(lo, hi, np.array([-2.0, -1.0, 0.0]), np.array([2.0, 1.0, 4.0]))
    np.testing.assert_allclose(bounded, [1.5 / 4, 0.0, 0.5])


def test_frozen_streams() -> None:
    t = ns(np.arange(10) * 0.5)
    moving = np.arange(10, dtype=float)[:, None]
    assert m.longest_frozen_s(moving, t) == (0.0, 0.0)
    stuck = moving.copy()
    stuck[3:8] = 3.0  # rows 3..7 equal: 2 s frozen out of 4.5
    longest, fraction = m.longest_frozen_s(stuck, t)
    assert longest == pytest.approx(2.0) and fraction == pytest.approx(2.0 / 4.5)
    frozen_s, fraction = m.longest_frozen_s(np.ones((10, 2)), t)
    assert frozen_s == pytest.approx(4.5) and fraction == 1.0


def test_idle_head_and_tail_give_keep_range() -> None:
    x = np.concatenate([np.zeros(5), np.linspace(0, 1, 10), np.ones(4)])[:, None]
    idle = m.idle_head_tail(x)
    assert (idle.head_steps, idle.tail_steps) == (5, 4)  # 19 rows, 18 steps: 5 + 9 + 4
    kept = x[idle.keep_start : idle.keep_end, 0]
    assert kept[0] == 0.0 and kept[-1] == 1.0 and len(kept) == 10  # exactly the ramp
    assert m.idle_head_tail(np.ones((5, 1))).keep_end == 0


def test_a_noisy_dimension_that_barely_moves_does_not_hide_the_rest() -> None:
    """A wrist roll that turns 0.1 rad with 2 mrad of sensor noise: 1 % of its range is
    under the noise, so it read as moving from the first row and nothing was trimmed."""
    rng = np.random.default_rng(3)
    joint = np.concatenate([np.zeros(15), (1 - np.cos(np.linspace(0, np.pi, 90))) / 2, np.ones(15)])
    x = np.column_stack([joint, 0.1 * joint]) + rng.normal(0, [1e-4, 2e-3], (joint.size, 2))
    idle = m.idle_head_tail(x)
    assert 13 <= idle.keep_start <= 15 + 9 and 105 - 9 <= idle.keep_end <= 107


@pytest.mark.parametrize("noise", [0.0, 0.001])
@pytest.mark.parametrize("hz", [50, 500])
def test_a_smooth_demonstration_at_a_high_rate_is_not_idle(hz: int, noise: float) -> None:
    """1 s at rest, a 3 s sweep of 1 rad, 1 s at rest, quantised or with sensor noise: at
    50 Hz the sweep moves 0.7 % of the range a step, at 500 Hz 0.07 %. A step-to-step rule
    called all of it idle and the keep range empty at 500 Hz, kept 0.6 s of 3 at 50 Hz, and
    read noise at rest as motion."""
    rng = np.random.default_rng(hz)
    rest, sweep = hz, 3 * hz
    t = np.linspace(0, np.pi, sweep)
    joint = np.concatenate([np.zeros(rest), (1 - np.cos(t)) / 2, np.ones(rest)])
    x = np.column_stack([joint, 0.3 * joint]) + rng.normal(0, noise, (joint.size, 2))
    idle = m.idle_head_tail(x)
    # The sweep is kept but for its first and last 6 % (under 1 % of the range from
    # the rest pose), and at most 0.1 s of the rest.
    assert rest - hz // 10 <= idle.keep_start <= rest + 0.08 * sweep
    assert rest + 0.92 * sweep <= idle.keep_end <= rest + sweep + hz // 10
    assert idle.head_steps == idle.keep_start and idle.tail_steps == x.shape[0] - idle.keep_end


def test_tracking_offset_against_latest_state() -> None:
    t_a = ns([0.0, 0.1, 0.2, 0.3])
    actions = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [4.0, 4.0]])
    t_s = ns([0.0, 0.2])
    state = np.array([[1.0, 0.0, 9.0], [3.0, 2.0, 9.0]])
    # pairs: a0-s0, a1-s0, a2-s1, a3-s1 over the 2 shared dims
    expected = np.mean(np.abs(actions - state[[0, 0, 1, 1], :2]))
    assert m.tracking_offset(actions, t_a, state, t_s) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("task", "problem"),
    [
        ("", "empty"),
        ("  ", "empty"),
        ("TODO", "placeholder"),
        ("N/A", "placeholder"),
        ("123", "no words"),
        ("go", "too short"),
        ("pick up the red block", None),
    ],
)
def test_instruction_problems(task: str, problem: str | None) -> None:
    assert m.instruction_problem(task) == problem


def test_report_matches_the_course_dataset_report() -> None:
    rng = np.random.default_rng(5)
    episodes = [rng.normal(size=(int(n), 3)) for n in rng.integers(20, 60, size=25)]
    success = [bool(x) for x in rng.integers(0, 2, size=25)]
    stats = [DimMoments.of(a).encode() for a in episodes]
    lengths = np.array([len(a) for a in episodes], dtype=float)
    jerks = np.array([m.jerk_per_step(a) for a in episodes])
    rep = build_report(
        ReportInput(
            dataset="d",
            episodes=25,
            scored=25,
            failed=0,
            success_true=sum(success),
            success_known=25,
            lengths=lengths,
            jerks=jerks,
            moments=np.array(stats),
            fingerprints=np.stack([np.concatenate([a[0], a[-1]]) for a in episodes]),
            fingerprint_population=25,
            action_low=None,
            action_high=None,
            flagged=0,
            jerk_outliers=2,
        )
    )
    # The course's numbers, computed its way.
    all_actions = np.concatenate(episodes)
    assert rep["success"]["rate"] == pytest.approx(sum(success) / 25)
    assert rep["length"]["mean"] == pytest.approx(np.mean(lengths))
    assert rep["length"]["std"] == pytest.approx(np.std(lengths))
    assert rep["total_transitions"] == sum(len(a) for a in episodes)
    for d, dim in enumerate(rep["actions"]["per_dim"]):
        col = all_actions[:, d]
        util = (col.max() - col.min()) / (2 * max(abs(col.max()), abs(col.min())) + 1e-8)
        assert dim["mean"] == pytest.approx(col.mean())
        assert dim["std"] == pytest.approx(col.std())
        assert (dim["min"], dim["max"]) == (col.min(), col.max())
        assert dim["utilisation"] == pytest.approx(util)
    assert rep["jerk"]["mean"] == pytest.approx(np.mean(jerks))
    # The count is the jerk_outlier rule's (time-normalised, leave-one-out), passed through.
    assert rep["jerk"]["above_mean_plus_2sigma"] == 2
    from scipy.spatial.distance import pdist

    fps = np.stack([np.concatenate([a[0], a[-1]]) for a in episodes])
    assert rep["diversity"]["mean"] == pytest.approx(np.mean(pdist(fps)))
    assert rep["diversity"]["sample_size"] == 25


def _glitched(rng: np.random.Generator, n: int, d: int, kind: str) -> np.ndarray:
    v = rng.normal(0, 1, (n, d)) * rng.uniform(1e-3, 1e3, d)
    if kind == "nan":
        v[rng.integers(0, n, 3), rng.integers(0, d, 3)] = np.nan
    elif kind == "inf":
        v[rng.integers(0, n), rng.integers(0, d)] = -np.inf
    elif kind == "frozen":
        v[n // 3 : n // 2] = v[n // 3]
    elif kind == "absurd":
        v[rng.integers(0, n), rng.integers(0, d)] = 3e38
    return v


@pytest.mark.parametrize("kind", ["clean", "nan", "inf", "frozen", "absurd"])
def test_metrics_agree_on_row_and_column_major_values(kind: str) -> None:
    # The core scorer passes column-major arrays and the fast paths skip masks when all is
    # finite: both must give what row-major input through the full paths gives.
    rng = np.random.default_rng(len(kind))
    t = np.cumsum(rng.integers(15_000_000, 25_000_000, 300)).astype(np.int64)
    rows = _glitched(rng, 300, 7, kind)
    cols = np.asfortranarray(rows)

    def same(a: object, b: object) -> None:
        if isinstance(a, float) and isinstance(b, float):
            assert a == pytest.approx(b, rel=1e-12, nan_ok=True)
        else:
            assert a == b

    with np.errstate(all="ignore"):
        same(m.jerk_per_step(rows), m.jerk_per_step(cols))
        same(m.jerk_per_second(rows, t), m.jerk_per_second(cols, t))
        assert m.idle_head_tail(rows) == m.idle_head_tail(cols)
        assert m.longest_frozen_s(rows, t) == m.longest_frozen_s(cols, t)
        assert m.nonfinite(rows) == m.nonfinite(cols)
        for limit in (None, 1e6, 0.5):
            assert m.out_of_range(rows, limit) == m.out_of_range(cols, limit)
        low, high = -np.ones(7), np.ones(7)
        assert m.out_of_range(rows, 1e6, low, high) == m.out_of_range(cols, 1e6, low, high)
        a, b = DimMoments.of(rows), DimMoments.of(cols)
        for part in ("count", "mean", "m2", "min", "max"):
            np.testing.assert_allclose(getattr(a, part), getattr(b, part), rtol=1e-12)
    if kind == "clean":  # the unmasked path against the masked one (a NaN row added)
        masked = DimMoments.of(np.vstack([rows, np.full((1, 7), np.nan)]))
        fast = DimMoments.of(rows)
        for part in ("count", "mean", "m2", "min", "max"):
            np.testing.assert_allclose(getattr(fast, part), getattr(masked, part), rtol=1e-12)


def test_out_of_range_finds_a_finite_value_past_the_limit_beside_an_inf() -> None:
    v = np.zeros((10, 3))
    v[2, 1] = np.inf  # the NaN check's business, not this one's
    assert m.out_of_range(v, 100.0) is None
    v[5, 2] = -250.0
    found = m.out_of_range(v, 100.0)
    assert found is not None and (found.count, found.worst, found.dim) == (1, -250.0, 2)


def test_timing_median_and_jitter_match_numpy() -> None:
    rng = np.random.default_rng(5)
    for n in (2, 3, 4, 101, 1000):
        t = np.cumsum(rng.integers(0, 30_000_000, n)).astype(np.int64)
        got = m.timing(t)
        dt = np.diff(t).astype(np.float64) / 1e9
        assert got.median_dt_s == float(np.median(dt))
        assert got.jitter == (float(dt.std()) / float(dt.mean()) if dt.mean() > 0 else None)


@pytest.mark.parametrize("seed", range(6))
def test_switch_dimensions_are_those_of_two_or_three_finite_values(seed: int) -> None:
    """Read off a few rows first (a motion has more values there than a switch has at all);
    the answer is the definition's whatever the rows hold: grippers, constants, NaN, ±inf,
    a switch whose second value comes only at the end."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 300))
    cols = [
        rng.normal(size=n),
        np.r_[np.zeros(n - 1), 1.0],
        np.full(n, 0.04),
        rng.choice([0.0, 0.08, np.nan, np.inf], n),
        rng.choice([-1.0, 0.0, 1.0, -np.inf], n),
        rng.integers(0, 4, n).astype(float),
    ]
    x = np.column_stack(cols)
    x[rng.integers(n), rng.integers(x.shape[1])] = np.nan
    want = [2 <= np.unique(c[np.isfinite(c)]).size <= m.DISCRETE_VALUES for c in x.T]
    assert m.discrete_dims(x).tolist() == want

"""Mixing weights, counts and draws: the course's table, limits, exact n, reproducibility."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.mixing import sampling, weights
from service.mixing.manifest import MixParams, Pool, plan

COURSE_SIZES = np.array([100000, 5000, 1000, 500], dtype=float)


# The table the course's example prints (`f"{p:.1%}"` for Bridge, RT-1, ALOHA, Custom with
# sizes 100k, 5k, 1k, 500), written out: the numbers, not the formula again.
COURSE_TABLE = {
    0.3: ["100.0%", "0.0%", "0.0%", "0.0%"],
    0.5: ["99.7%", "0.2%", "0.0%", "0.0%"],
    1.0: ["93.9%", "4.7%", "0.9%", "0.5%"],
    2.0: ["71.7%", "16.0%", "7.2%", "5.1%"],
}


@pytest.mark.parametrize("T", sorted(COURSE_TABLE))
def test_course_weight_table_reproduced(T: float) -> None:
    w = weights.temperature_weights(COURSE_SIZES, T)
    assert [f"{p:.1%}" for p in w] == COURSE_TABLE[T]
    assert w.sum() == pytest.approx(1.0, abs=1e-12)


def test_temperature_direction_follows_the_formula() -> None:
    sharp = weights.temperature_weights(COURSE_SIZES, 0.5)
    flat = weights.temperature_weights(COURSE_SIZES, 2.0)
    prop = weights.proportional_weights(COURSE_SIZES)
    assert sharp[0] > prop[0] > flat[0]  # T < 1 concentrates on the largest dataset
    np.testing.assert_allclose(weights.temperature_weights(COURSE_SIZES, math.inf), 0.25)
    assert list(weights.temperature_weights(COURSE_SIZES, 0.0)) == [1.0, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(
        weights.exponent_weights(COURSE_SIZES, 0.5), weights.temperature_weights(COURSE_SIZES, 2.0)
    )


def test_extreme_temperatures_stay_finite_and_normalised() -> None:
    sizes = np.array([1e7, 9.9e6, 5e6, 10.0])
    p = weights.temperature_weights(sizes, 0.01)  # naive n**100 overflows
    assert np.isfinite(p).all() and p.sum() == pytest.approx(1.0, abs=1e-12)
    assert p[0] > p[1] > p[2] >= 0
    zero = weights.temperature_weights(np.array([10.0, 0.0, 5.0]), 1.0)
    assert zero[1] == 0 and zero.sum() == pytest.approx(1.0)


def test_task_balanced_and_quality_weights() -> None:
    p = weights.task_balanced_weights([{"pick": 90, "place": 10}, {"pick": 10}, {"wipe": 5}])
    np.testing.assert_allclose(p, [(0.9 + 1.0) / 3, 0.1 / 3, 1 / 3])
    q, notes = weights.quality_weights(
        np.array([0.9, 0.5, np.nan]), np.array([2.0, 4.0, 1.0]), np.array([10.0, 10.0, 10.0])
    )
    assert q.sum() == pytest.approx(1.0) and notes and "mean" in notes[0]
    np.testing.assert_allclose(
        q / q[0], [1.0, (0.5 * 1.0) / (0.9 * 0.5), (0.7 * 0.25) / (0.9 * 0.5)]
    )


def test_repeat_cap_redistributes() -> None:
    sizes = np.array([1000.0, 10.0, 10.0])
    p = weights.uniform_weights(sizes)
    capped, which = weights.cap_epochs(p, sizes, n=300, max_epochs=2)
    assert which == [1, 2]
    np.testing.assert_allclose(capped * 300, [260, 20, 20])
    with pytest.raises(ValueError, match="exceed"):
        weights.cap_epochs(p, np.array([1.0, 1.0, 1.0]), n=300, max_epochs=2)


@pytest.mark.parametrize("n", [1, 7, 100, 100_003])
def test_apportionment_gives_exactly_n(n: int) -> None:
    p = weights.temperature_weights(np.array([5e5, 3e4, 2e4, 7.0, 1.0]), 2.0)
    counts = sampling.apportion(p, n)
    assert counts.sum() == n and np.all(np.abs(counts - p * n) < 1)
    assert sampling.multinomial(p, n, seed=1).sum() == n


def test_draws_cycle_permutations_and_are_seeded() -> None:
    rng = sampling.dataset_rng(7, "tiny")
    idx = sampling.draw(5, 12, rng, replacement=False)
    assert (
        len(idx) == 12 and sorted(idx[:5]) == list(range(5)) and sorted(idx[5:10]) == list(range(5))
    )
    assert sampling.repeats(idx) == (7, 3)
    again = sampling.draw(5, 12, sampling.dataset_rng(7, "tiny"), replacement=False)
    assert np.array_equal(idx, again)
    other = sampling.draw(5, 12, sampling.dataset_rng(8, "tiny"), replacement=False)
    assert not np.array_equal(idx, other)
    assert len(sampling.draw(5, 3, rng, replacement=True)) == 3


def test_plan_and_formats_on_a_power_law_mix() -> None:
    """Pure core, 20,000 episodes: exactly n, reproducible, nothing short, formats agree."""
    import json

    from service.mixing import formats, manifest

    sizes = [12_000, 5_000, 2_000, 700, 250, 50]
    pools = []
    for d, size in enumerate(sizes):
        order = range(size - 1, -1, -1)  # given unsorted on purpose: pools sort by id
        pools.append(
            manifest.Pool.of(
                f"ds{d}",
                [f"{d:02d}{i:030x}" for i in order],
                [f"task{i % 3}" for i in order],
                [f"{d:02d}{i:062x}" for i in order],
                [100.0] * size,
            )
        )
    p = manifest.MixParams(strategy="uniform", n=30_000, seed=5)
    pl, used = manifest.plan(pools, p)
    assert pl.head["n"] == 30_000 and sum(pl.head["counts"].values()) == 30_000
    assert pl.head["counts"]["ds5"] == 5_000 and pl.head["datasets"]["ds5"]["max_uses"] == 100
    again, _ = manifest.plan(pools, p)
    assert (again.position == pl.position).all() and again.head == pl.head
    table = manifest.task_table(used)
    cols = manifest.columns(pl, used, table)
    names = [u.dataset for u in used]
    doc = json.loads(formats.to_json(pl.head, cols, names, table, manifest.MCAP_URL))
    assert len(doc["entries"]) == 30_000
    for e in doc["entries"][:500]:
        d, i = int(e["dataset"][2:]), int(e["episode_id"][2:], 16)
        assert e["episode_id"][:2] == e["sha256"][:2] == f"{d:02d}"
        assert int(e["sha256"][2:], 16) == i and e["task"] == f"task{i % 3}"
    lines = b"".join(
        formats.to_ndjson(pl.head, [cols], names, table, manifest.MCAP_URL)
    ).splitlines()
    assert [json.loads(x) for x in lines[1:]] == doc["entries"]


def _task_pool(name: str, tasks: dict[str, int]) -> Pool:
    labels = [t for t, k in tasks.items() for _ in range(k)]
    ids = [f"{name}{i:030d}" for i in range(len(labels))]
    return Pool.of(name, ids, labels, ["0" * 64] * len(labels), [100.0] * len(labels))


def test_task_balanced_realises_equal_task_shares() -> None:
    # The example: four tasks over three datasets of very different task makeup.
    pools = [
        _task_pool("A", {"drawer": 90, "wipe": 10}),
        _task_pool("B", {"cups": 100}),
        _task_pool("C", {"drawer": 20, "towel": 5}),
    ]
    pl, ordered = plan(pools, MixParams(strategy="task-balanced", n=4000, seed=3))
    tasks = [
        ordered[int(i)].task_names[int(ordered[int(i)].tasks[int(pos)])]
        for i, pos in zip(pl.pool_index, pl.position, strict=True)
    ]
    shares = {t: tasks.count(t) / len(tasks) for t in set(tasks)}
    assert shares == {"drawer": 0.25, "wipe": 0.25, "cups": 0.25, "towel": 0.25}
    assert pl.head["tasks"] == {"cups": 1000, "drawer": 1000, "towel": 1000, "wipe": 1000}
    # drawer's quarter is split 90:20 between A and C, by their eligible drawer episodes.
    assert pl.head["datasets"]["A"]["tasks"] == {"drawer": 818, "wipe": 1000}
    assert pl.head["datasets"]["C"]["tasks"] == {"drawer": 182, "towel": 1000}
    assert sum(pl.head["counts"].values()) == 4000
    again, _ = plan(pools, MixParams(strategy="task-balanced", n=4000, seed=3))
    assert np.array_equal(again.position, pl.position)


def test_a_refresh_shares_unchanged_columns_and_keeps_the_judgement_that_reads_them() -> None:
    """A review changes only verdicts: the refreshed segment reuses every other column array
    (no copy of a large dataset) and the relative judgement computed on them; a change to a
    judged column (a rescore's length) gets a fresh judgement."""
    from service.mixing import memo
    from service.mixing.index import Segment, _upsert

    n = 6
    cols = {
        "id": np.array([f"{i:032x}" for i in range(n)], dtype="S32"),
        "status": np.zeros(n, np.int8),
        "flags": np.zeros(n, np.uint64),
        "length": np.array([10.0, np.nan, 12.0, 11.0, 9.0, 10.5]),
        "jerk": np.ones(n),
        "cameras": np.full(n, np.nan),
        "task": np.zeros(n, np.int32),
        "duration": np.array([2.0, 2.4, np.nan, 2.2, 1.8, 2.1]),
        "verdict": np.zeros(n, np.int8),
    }
    old = Segment("d", cols, 1)
    assert memo.memo(old, ("judged", "mad"), lambda: "judgement") == "judgement"
    assert memo.memo(old, ("pool", "any"), lambda: "pool") == "pool"

    def row(i: int, **changes: object) -> dict[str, np.ndarray]:
        return {k: np.array([changes.get(k, v[i])], dtype=v.dtype) for k, v in cols.items()}

    reviewed = _upsert(old.cols, row(1, verdict=2))  # row 1's length is NaN: still "the same"
    assert reviewed["verdict"].tolist() == [0, 2, 0, 0, 0, 0]
    assert cols["verdict"].tolist() == [0] * n  # the old snapshot's arrays are untouched
    assert all(reviewed[k] is cols[k] for k in cols if k != "verdict")
    new = Segment("d", reviewed, 2)
    memo.carry(old, new)
    assert memo.memo(new, ("judged", "mad"), lambda: "again") == "judgement"
    assert memo.memo(new, ("pool", "any"), lambda: "fresh pool") == "fresh pool"

    rescored = _upsert(reviewed, row(2, length=40.0))
    assert rescored["length"] is not cols["length"] and rescored["length"][2] == 40.0
    again = Segment("d", rescored, 3)
    memo.carry(new, again)
    assert memo.memo(again, ("judged", "mad"), lambda: "rejudged") == "rejudged"
    longer = Segment("d", _upsert(rescored, row(3, duration=9.0)), 4)  # what the rule judges
    memo.carry(again, longer)
    assert memo.memo(longer, ("judged", "mad"), lambda: "by duration") == "by duration"

    inserted = _upsert(old.cols, {k: v[:1] for k, v in row(0).items()} | {
        "id": np.array([f"{99:032x}"], dtype="S32")
    })  # fmt: skip
    assert inserted["id"].size == n + 1 and all(inserted[k] is not cols[k] for k in cols)

"""The eligibility generation on PostgreSQL: sixteen counter rows, each writer bumping one, and
readers that stay exact when writers on different rows commit out of order."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator

import pytest
from sqlalchemy import select, text, update

from service.db import generation
from service.db.engine import reading, transaction
from service.db.models import Counter, Episode
from service.mixing.index import EligibilityIndex
from service.runtime import Runtime

POSTGRES = pytest.mark.parametrize("settings", ["postgresql+s3"], indirect=True)


def _episode(i: int, dataset: str = "d") -> Episode:
    return Episode(
        id=f"{i:032x}",
        sha256=f"{i * 7919:064x}",
        size_bytes=1,
        dataset=dataset,
        task="t",
        embodiment="e",
        status="scored",
        success=True,
        created_at=dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
    )


@pytest.fixture
def stripe(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[int]]:
    """Which eligibility row the next bumps take, in order (row 0 once they run out)."""
    order: list[int] = []
    monkeypatch.setattr(generation, "_pick", lambda n: order.pop(0) if order else 0)
    yield order


@POSTGRES
def test_rows_hand_out_values_of_their_own_residue(runtime: Runtime, stripe: list[int]) -> None:
    with reading(runtime.factory) as s:
        before = generation.marks(s)
    assert len(before) == generation.STRIPES
    assert [m % generation.STRIPES for m in before] == list(range(generation.STRIPES))
    stripe += [3, 3, 11]
    values = []
    for _ in range(3):
        with transaction(runtime.factory) as s:
            values.append(generation.bump(s))
    assert [v % generation.STRIPES for v in values] == [3, 3, 11]
    assert values[0] < values[1]
    with reading(runtime.factory) as s:
        after = generation.marks(s)
        assert generation.current(s) == sum(after)
    assert after[3] == values[1] and after[11] == values[2]
    assert [a - b for a, b in zip(after, before, strict=True) if a != b] == [
        2 * generation.STRIPES,
        generation.STRIPES,
    ]


@POSTGRES
def test_a_transaction_that_bumps_twice_holds_one_row(runtime: Runtime, stripe: list[int]) -> None:
    """Two rows' locks in one transaction could deadlock against another taking them in the
    other order; so every bump of a transaction goes to the row its first one drew."""
    stripe += [4, 12]
    with transaction(runtime.factory) as s:
        values = [generation.bump(s) for _ in range(3)]
    assert [v % generation.STRIPES for v in values] == [4, 4, 4]
    assert values == sorted(set(values))
    with transaction(runtime.factory) as s:  # the next transaction draws again
        assert generation.bump(s) % generation.STRIPES == 12


@POSTGRES
def test_writers_on_different_rows_do_not_wait_for_each_other(
    runtime: Runtime, stripe: list[int]
) -> None:
    """Two open transactions bump; on one row the second would block until the first
    commits (the lock timeout turns that into an error here)."""
    stripe += [2, 9]
    first, second = runtime.factory(), runtime.factory()
    try:
        generation.bump(first)
        second.execute(text("SET LOCAL lock_timeout = '2s'"))
        generation.bump(second)  # would raise LockNotAvailable on the same row
        second.commit()
        first.commit()
    finally:
        first.close()
        second.close()


@POSTGRES
def test_the_index_sees_writes_committed_out_of_order(runtime: Runtime, stripe: list[int]) -> None:
    """A writer on row 2 takes its value before a writer on row 9 and commits after it. A
    reader between the commits sees the second write only; the next read catches the first,
    though its stamp is below what the reader has seen of row 9."""
    with transaction(runtime.factory) as s:
        s.add_all([_episode(i) for i in range(4)])
        generation.bump(s, [f"{i:032x}" for i in range(4)])
    index = EligibilityIndex()

    def success() -> dict[str, bool]:
        with reading(runtime.factory) as s:
            snap = index.snapshot(s)
        cols = snap.segments["d"].cols
        return {
            bytes(i).decode(): bool(v == 1)
            for i, v in zip(cols["id"], cols["success"], strict=True)
        }

    assert set(success().values()) == {True}
    loads = index.loads
    stripe += [2, 9]
    slow, fast = runtime.factory(), runtime.factory()
    try:
        slow.execute(update(Episode).where(Episode.id == f"{0:032x}").values(success=False))
        slow_value = generation.bump(slow, [f"{0:032x}"])
        fast.execute(update(Episode).where(Episode.id == f"{1:032x}").values(success=False))
        fast_value = generation.bump(fast, [f"{1:032x}"])
        fast.commit()
        seen = success()
        assert not seen[f"{1:032x}"] and seen[f"{0:032x}"]  # the slow write is not committed
        slow.commit()
    finally:
        slow.close()
        fast.close()
    assert slow_value % generation.STRIPES == 2 and fast_value % generation.STRIPES == 9
    seen = success()
    assert not seen[f"{0:032x}"] and not seen[f"{1:032x}"]
    assert index.loads == loads  # both read incrementally


@POSTGRES
def test_the_migration_starts_every_row_above_every_stamp(runtime: Runtime) -> None:
    """Rows stamped before the split are never taken for a row's own: after 0023 each row
    starts above the one counter's last value, at its residue."""
    from service.db import migrate

    engine = runtime.engine
    migrate.downgrade(engine, "0022")
    with transaction(runtime.factory) as s:
        names = s.scalars(select(Counter.name).where(Counter.name.like("eligibility%"))).all()
        assert names == ["eligibility"]
        s.execute(update(Counter).where(Counter.name == "eligibility").values(value=1234))
    migrate.upgrade(engine)
    with reading(runtime.factory) as s:
        marks = generation.marks(s)
        plans = s.execute(
            text(
                "EXPLAIN SELECT id FROM episodes WHERE change_seq % 16 = 3 AND change_seq > 10 "
                "ORDER BY change_seq % 16, change_seq LIMIT 5"
            )
        ).all()
    assert all(m > 1234 for m in marks)
    assert [m % generation.STRIPES for m in marks] == list(range(generation.STRIPES))
    assert max(marks) - min(marks) == generation.STRIPES - 1
    assert "ix_episodes_change_stripe" in " ".join(p[0] for p in plans)

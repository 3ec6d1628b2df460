"""PostgreSQL's full load of the mixing index (each column of an id range aggregated into one
value, ranges read at once, split by pyarrow) reads exactly what the row-by-row read of the same
episodes does, awkward text included."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from sqlalchemy.orm import sessionmaker

from service.db.engine import make_engine, reading, transaction
from service.db.models import Episode, EpisodeFlag
from service.mixing import aggregate
from service.mixing.index import EligibilityIndex
from service.runtime import Runtime

POSTGRES = pytest.mark.parametrize("settings", ["postgresql+s3"], indirect=True)

TEXTS = [
    "",
    "plain",
    'a "quoted", comma',
    "line\nbreak",
    "tab\there",
    "back\\slash",
    "ünï €",
    "\\N",
]
ODD = {  # one episode that the fast form cannot carry: its range is read again in the safe form
    "separator": {"task": "ctrl\x01a"},
    "short id": {"id": "short"},
}


@POSTGRES
@pytest.mark.parametrize("parts", [1, 6])
@pytest.mark.parametrize("odd", [None, *ODD])
def test_bulk_load_equals_the_row_read(
    runtime: Runtime, parts: int, odd: str | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    if parts > 1:  # id ranges read on parallel connections, one dataset across several
        monkeypatch.setattr(aggregate, "SPLIT_FROM", 0)
        monkeypatch.setattr(aggregate, "PART_ROWS", 300 // parts)
    statements: list[str] = []
    fetch = aggregate._fetch

    def counted(raw: object, sql: str, params: list[str]) -> object:
        statements.append("safe" if sql.startswith("SELECT " + aggregate.SAFE) else "fast")
        return fetch(raw, sql, params)

    monkeypatch.setattr(aggregate, "_fetch", counted)
    rng = np.random.default_rng(3)
    with transaction(runtime.factory) as s:
        for i in range(300):
            row = dict(
                id=f"{i:032x}",
                sha256=f"{i * 7919:064x}",
                size_bytes=1,
                dataset=f"d{i % 3}" if i % 5 else TEXTS[2],
                task=TEXTS[i % len(TEXTS)],
                embodiment=TEXTS[(i + 1) % len(TEXTS)],
                robot_id=f"r{i % 4}",
                operator=None if i % 3 == 0 else TEXTS[i % len(TEXTS)],
                status=["scored", "queued", "failed"][i % 3],
                success=[None, True, False][i % 3],
                created_at=dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
                + dt.timedelta(microseconds=int(rng.integers(0, 10**12))),
                length=None if i % 4 == 0 else float(rng.normal(100, 10)),
                jerk=None if i % 6 == 0 else float(rng.gamma(2.0)),
                duration=None if i % 8 == 1 else float(rng.normal(2, 0.2)),
                cameras=None if i % 7 == 0 else i % 3,
            )
            if odd is not None and i == 150:
                row.update(ODD[odd])
            s.add(Episode(**row))
            s.flush()
            for reason in ("too_short",) * (i % 5 == 0) + ("nan_values",) * (i % 7 == 0):
                s.add(EpisodeFlag(episode_id=row["id"], reason=reason, scorer="t",
                                  scorer_version="1"))  # fmt: skip
    with reading(runtime.factory) as s:
        ids = list(s.scalars(Episode.__table__.select().with_only_columns(Episode.id)))
        bulk_index, row_index = EligibilityIndex(), EligibilityIndex()
        assert len(aggregate._ranges(s, 2)) == parts
        copied = bulk_index._reader.read(s, None)  # the COPY path (PostgreSQL, every episode)
        rowwise = row_index._reader.read(s, ids)  # the same episodes through the driver
    assert statements.count("safe") == (odd is not None)
    assert statements.count("fast") == parts  # each range once in the fast form
    assert sorted(copied) == sorted(rowwise)
    for dataset, cols in copied.items():
        other = rowwise[dataset]
        assert set(cols) == set(other)
        for name, values in cols.items():
            theirs = other[name]
            if name in ("task", "embodiment", "robot", "operator"):
                vocab = {"task": "tasks", "embodiment": "embodiments", "robot": "robots"}.get(
                    name, "operators"
                )
                mine = [getattr(bulk_index, vocab).names[c] for c in values]
                assert mine == [getattr(row_index, vocab).names[c] for c in theirs], name
            elif name == "status":
                assert [bulk_index.statuses.names[c] for c in values] == [
                    row_index.statuses.names[c] for c in theirs
                ]
            else:
                assert values.dtype == theirs.dtype, name
                np.testing.assert_array_equal(values, theirs, err_msg=name)


@POSTGRES
def test_a_pool_of_one_connection_loads_on_it_alone(
    runtime: Runtime, monkeypatch: pytest.MonkeyPatch
) -> None:
    """WINNOW_DB_POOL_SIZE=1 and no overflow: the ranges are read one after another on the
    session's own connection, not left waiting for a second one."""
    monkeypatch.setattr(aggregate, "SPLIT_FROM", 0)
    monkeypatch.setattr(aggregate, "PART_ROWS", 10)
    with transaction(runtime.factory) as s:
        for i in range(40):
            s.add(Episode(id=f"{i:032x}", sha256=f"{i:064x}", size_bytes=1, dataset=f"d{i % 2}"))
    engine = make_engine(runtime.settings.database_url, pool_size=1, max_overflow=0)
    engine.pool._timeout = 2  # type: ignore[attr-defined]  # a wait would fail fast, not hang
    try:
        with reading(sessionmaker(engine)) as s:
            assert len(aggregate._ranges(s, 4)) == 4
            loaded = EligibilityIndex()._reader.read(s, None)
    finally:
        engine.dispose()
    assert {name: cols["id"].size for name, cols in loaded.items()} == {"d0": 20, "d1": 20}

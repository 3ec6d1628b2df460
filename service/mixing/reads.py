"""Reading the mixing index's columns from the database: everything, or the episodes a
write stamped since the index last looked (`changed`). Only plain DB-API tuples, in batches, and
timestamps in the form each driver hands over cheapest.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import (
    ARRAY,
    BigInteger,
    ColumnElement,
    Select,
    String,
    any_,
    bindparam,
    cast,
    extract,
    func,
    select,
)
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import Episode, EpisodeFlag, Review
from service.db.rows import fetch_tuples, iter_tuples
from service.episodes import audit
from service.mixing import aggregate, arrow
from service.mixing.columns import COLUMNS, FAILED, VERDICTS, Columns, Reasons, Vocab
from service.scoring.core import failure_draw

LOAD_BATCH = 50_000
EPOCH = np.datetime64("1970-01-01T00:00:00", "us")


class Reader:
    """Turns rows into columns, coding strings with the index's vocabularies."""

    def __init__(self, vocabs: dict[str, Vocab], statuses: Vocab, reasons: Reasons) -> None:
        self.vocabs = vocabs  # by CODED's names: tasks, embodiments, robots, operators
        self.statuses = statuses
        self.reasons = reasons

    def read(
        self, session: Session, ids: list[str] | None, *, bulk: bool = True
    ) -> dict[str, Columns]:
        """Every episode (ids None), or those in `ids`, by dataset, sorted by id. `bulk`: load
        everything as aggregated columns where the database has them (PostgreSQL); False reads
        rows through the driver (benchmarks compare the two)."""
        # One table: the length, jerk and duration the relative rules judge are kept on the
        # episode's row (migrations 0022, 0026): a full load is one scan, no join per episode.
        query = select(
            Episode.dataset,
            Episode.id,
            Episode.sha256,
            Episode.task,
            Episode.embodiment,
            Episode.robot_id,
            func.coalesce(Episode.operator, ""),
            Episode.status,
            Episode.success,
            _created(session),
            Episode.length,
            Episode.jerk,
            Episode.cameras,
            Episode.duration,
        )
        names = Vocab()
        parts: list[Columns]
        # A full load reads the table in its own order and sorts in numpy below: walking the
        # (dataset, id) index visits the rows at random, which took 1.9 of the COPY's 4.1 s at
        # 10^6 episodes on PostgreSQL, and numpy sorts time-ordered ids in milliseconds.
        if ids is None and bulk and session.get_bind().dialect.name == "postgresql":
            # Each column of an id range as one aggregated value, several ranges at once
            # (service/mixing/aggregate.py), typed by pyarrow.
            parts = [self._arrow_columns(b, names) for b in aggregate.batches(session) if b]
        elif ids is None:  # in batches: 10^6 rows as Python tuples would take ~700 MB at once
            parts = [
                self._columns(rows, names)
                for rows in iter_tuples(session, query, LOAD_BATCH)
                if rows
            ]
        else:
            rows = [
                r
                for among in _among(session, Episode.id, ids)
                for r in fetch_tuples(session, query.where(among))
            ]
            parts = [self._columns(sorted(rows), names)] if rows else []
        if not parts:
            return {}
        # Column by column, each batch's piece dropped once joined: the load's peak is the
        # index plus one column, not twice the index (1.6 GB of columns at 10^7 episodes).
        cols = {k: np.concatenate([p.pop(k) for p in parts]) for k in list(parts[0])}
        codes = cols.pop("dataset")
        # Flags and verdicts by episode id alone, on the whole columns: no join, no dataset
        # column read again (each segment below is a view of them).
        by_id = np.argsort(cols["id"], kind="stable")  # a merge of sorted runs: fast
        where = _Locator(cols["id"], by_id)
        self._flags(session, cols, where, ids)
        self._verdicts(session, cols, where, ids)
        if ids is None:  # by dataset, then id; a column at a time, so the peak is one column
            # int16 codes sort by radix, 3x faster than int32 ones
            small = codes.astype(np.int16) if len(names.names) < 2**15 else codes
            order = by_id[np.argsort(small[by_id], kind="stable")]
            codes = codes[order]
            for k in cols:
                cols[k] = cols[k][order]
        cuts = (np.flatnonzero(np.diff(codes)) + 1).tolist()  # rows come sorted by dataset
        out: dict[str, Columns] = {}
        for lo, hi in zip([0, *cuts], [*cuts, codes.size], strict=True):
            out[names.names[int(codes[lo])]] = {k: v[lo:hi] for k, v in cols.items()}
        return out

    def _columns(self, rows: Sequence[tuple[Any, ...]], names: Vocab) -> Columns:
        (
            datasets,
            ids,
            shas,
            tasks,
            embodiments,
            robots,
            operators,
            statuses,
            success,
            created,
            lengths,
            jerks,
            cameras,
            durations,
        ) = zip(*rows, strict=True)
        v = self.vocabs
        cols: Columns = {
            "dataset": names.codes(datasets),
            "id": np.array(ids, dtype="S32"),
            "sha256": np.array(shas, dtype="S64"),
            "task": v["tasks"].codes(tasks),
            "embodiment": v["embodiments"].codes(embodiments),
            "robot": v["robots"].codes(robots),
            "operator": v["operators"].codes(operators),
            "status": self.statuses.codes(statuses).astype(np.int8),
            "success": _outcomes(success),
            "created": _micros(created),
            "length": np.array(lengths, dtype=np.float64),  # None (no metric) becomes NaN
            "jerk": np.array(jerks, dtype=np.float64),
            "cameras": np.array(cameras, dtype=np.float64),
            "duration": np.array(durations, dtype=np.float64),
        }
        for name, (dtype, fill) in COLUMNS.items():
            if name not in cols:
                cols[name] = np.full(len(rows), fill, dtype=dtype)
        return cols

    def _arrow_columns(self, batch: Any, names: Vocab) -> Columns:
        """`_columns` for a pyarrow record batch of the same query."""
        col = batch.column
        v = self.vocabs
        cols: Columns = {
            "dataset": arrow.codes(col(0), names),
            "id": arrow.fixed(col(1), 32),
            "sha256": arrow.fixed(col(2), 64),
            "task": arrow.codes(col(3), v["tasks"]),
            "embodiment": arrow.codes(col(4), v["embodiments"]),
            "robot": arrow.codes(col(5), v["robots"]),
            "operator": arrow.codes(col(6), v["operators"]),
            "status": arrow.codes(col(7), self.statuses).astype(np.int8),
            "success": arrow.outcomes(col(8)),
            "created": col(9).to_numpy(zero_copy_only=False).astype(np.int64),
            "length": arrow.floats(col(10)),
            "jerk": arrow.floats(col(11)),
            "cameras": arrow.floats(col(12)),
            "duration": arrow.floats(col(13)),
        }
        for name, (dtype, fill) in COLUMNS.items():
            if name not in cols:
                cols[name] = np.full(batch.num_rows, fill, dtype=dtype)
        return cols

    def _flags(
        self, session: Session, cols: Columns, rows: _Locator, ids: list[str] | None
    ) -> None:
        by_reason = None
        if ids is None and session.get_bind().dialect.name == "postgresql":
            by_reason = aggregate.flagged(session)  # one value per reason, not a row per flag
        if by_reason is None:
            q = select(EpisodeFlag.episode_id, EpisodeFlag.reason)
            found = _rows(session, q, EpisodeFlag.episode_id, ids)
            grouped: dict[str, list[str]] = {}
            for eid, reason in found:
                grouped.setdefault(reason, []).append(eid)
            by_reason = list(grouped.items())
        for reason, eids in by_reason:
            pos, ok = rows.find(eids)
            # An episode holds a reason once (the flags' key), so no two positions repeat.
            cols["flags"][pos[ok]] |= np.uint64(1 << self.reasons.code(str(reason)))
        failed = np.flatnonzero(cols["flags"] & np.uint64(1 << self.reasons.code(FAILED)))
        cols["fail_u"][failed] = [failure_draw(e.decode()) for e in cols["id"][failed]]

    def _verdicts(
        self, session: Session, cols: Columns, rows: _Locator, ids: list[str] | None
    ) -> None:
        # In review order; an episode's reviews all fall in one chunk of ids.
        q = select(Review.episode_id, Review.verdict).order_by(Review.id)
        latest = dict(_rows(session, q, Review.episode_id, ids))  # the last verdict wins
        if not latest:
            return
        pos, ok = rows.find(list(latest))
        codes = np.array([VERDICTS.get(v, 0) for v in latest.values()], dtype=np.int8)
        cols["verdict"][pos[ok]] = codes[ok]


class _Locator:
    """Rows of an id column in any order."""

    def __init__(self, ids: npt.NDArray[Any], order: npt.NDArray[Any]) -> None:
        """`order`: the stable argsort of `ids`."""
        self._order = order
        self._sorted = ids[order]

    def find(self, ids: Sequence[str] | npt.NDArray[Any]) -> tuple[Any, Any]:
        """Each id's row, and whether it is there at all (0 where not)."""
        pos, ok = _positions(self._sorted, ids)
        return np.where(ok, self._order[pos], 0), ok


# Changed episodes beyond which loading afresh is cheaper: a share of the index, since a full
# load costs ~2 µs an episode and reading a changed one again ~25 µs (PostgreSQL at 10^6:
# 10^5 changed in 2.4 s, everything in 1.5–2.4 s), and at least REFRESH_MIN.
REFRESH_SHARE = 0.05
REFRESH_MIN = 1_000


def refresh_limit(episodes: int) -> int:
    return max(REFRESH_MIN, int(episodes * REFRESH_SHARE))


CHUNK = 500  # ids per IN (...) list (SQLite)
ARRAY_CHUNK = 50_000  # ids per array parameter (PostgreSQL)


def changed(
    session: Session, since: generation.Marks, now: generation.Marks, limit: int
) -> list[str] | None:
    """Ids stamped above `since` by the eligibility rows that moved on to `now`
    (service/db/generation.py), or None when there are more than `limit` (`refresh_limit`:
    a full load is cheaper).

    One statement per row that moved, each ordered by its index's columns with a LIMIT: that
    makes every planner walk the index, even on a PostgreSQL table that has not been analysed
    since a bulk load.
    """
    ids: list[str] = []
    order = generation.index_order(Episode.change_seq, len(since))
    for cond in generation.after(Episode.change_seq, since, now):
        ids += session.scalars(
            select(Episode.id).where(cond).order_by(*order).limit(limit + 1 - len(ids))
        )
        if len(ids) > limit:
            return None
    return list(dict.fromkeys(ids))  # a row restamped on another row meanwhile comes twice


def departures(
    session: Session, since: generation.Marks, now: generation.Marks
) -> dict[str, list[str]]:
    """Dataset -> ids that left it (moved elsewhere or deleted) in writes stamped above
    `since`: rows the index must drop before it reads the changed episodes again."""
    out: dict[str, list[str]] = {}
    for episode_id, dataset in audit.departures(session, since, now):
        out.setdefault(dataset, []).append(episode_id)
    return out


def _among(session: Session, key: Any, ids: list[str]) -> list[ColumnElement[bool]]:
    """Conditions that together select `ids` by `key`, a few statements' worth. PostgreSQL takes
    them as one array parameter per ARRAY_CHUNK ids: IN lists of 500 bound values each cost
    SQLAlchemy and the driver ~5 ms a statement to build, 85 µs per id changed."""
    if session.get_bind().dialect.name == "postgresql":
        return [
            key == any_(bindparam(f"b_ids_{lo}", ids[lo : lo + ARRAY_CHUNK], type_=ARRAY(String)))
            for lo in range(0, len(ids), ARRAY_CHUNK)
        ]
    return [key.in_(ids[lo : lo + CHUNK]) for lo in range(0, len(ids), CHUNK)]


def _rows(
    session: Session, q: Select[*tuple[Any, ...]], key: Any, ids: list[str] | None
) -> list[tuple[Any, ...]]:
    """`q`'s rows, for every episode or only for `ids` (looked up by `key`, chunk by chunk)."""
    if ids is None:
        return fetch_tuples(session, q)
    return [
        row for among in _among(session, key, ids) for row in fetch_tuples(session, q.where(among))
    ]


def _outcomes(values: Sequence[Any]) -> npt.NDArray[np.int8]:
    """success as -1 (unknown), 0 or 1; None becomes NaN on the way."""
    as_float = np.array(values, dtype=np.float64)
    return np.where(np.isnan(as_float), -1, as_float != 0).astype(np.int8)


def _positions(
    sorted_ids: npt.NDArray[Any], ids: Sequence[str] | npt.NDArray[Any]
) -> tuple[Any, Any]:
    """Where each id sits in `sorted_ids`, and whether it is there at all."""
    want = np.array(ids, dtype="S32")
    pos = np.searchsorted(sorted_ids, want)
    ok = pos < sorted_ids.size
    ok[ok] = sorted_ids[pos[ok]] == want[ok]
    return np.where(ok, pos, 0), ok


def _created(session: Session) -> Any:
    """created_at as the driver hands it over cheapest: SQLite's text (numpy parses it in
    bulk), PostgreSQL's epoch microseconds (building 10^6 datetime objects took seconds)."""
    if session.get_bind().dialect.name == "postgresql":
        micros = extract("epoch", Episode.created_at) * 1_000_000
        return cast(func.round(micros), BigInteger)
    return Episode.created_at


def _micros(values: Sequence[Any]) -> npt.NDArray[np.int64]:
    """Naive-UTC timestamps (text, epoch µs or datetime) as epoch µs."""
    if values and isinstance(values[0], str):  # numpy reads "YYYY-MM-DD HH:MM:SS.ffffff"
        stamps = np.array(values, dtype="datetime64[us]")
    elif values and isinstance(values[0], int):
        return np.array(values, dtype=np.int64)
    else:
        stamps = np.array(
            [v.replace(tzinfo=None) if isinstance(v, dt.datetime) else v for v in values],
            dtype="datetime64[us]",
        )
    return (stamps - EPOCH).astype(np.int64)


def micros_of(t: dt.datetime) -> int:
    naive = t.astimezone(dt.UTC).replace(tzinfo=None)
    return int((np.datetime64(naive, "us") - EPOCH).astype(np.int64))

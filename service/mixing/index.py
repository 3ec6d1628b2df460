"""The eligibility index: what a mix reads of every episode, as numpy columns per dataset.

One index lives in each API process. The first mix loads it (one read of the episodes, their
length and jerk, flags and verdicts); after that each request reads the eligibility generation
and, when it moved, only the episodes stamped above the generation the index holds
(`episodes.change_seq`, see service/db/generation.py). So a mix after an upload or a review reads
a handful of rows, not 10^6.

Segments are immutable: a refresh builds new ones for the datasets that changed and swaps the
snapshot in one assignment, so a request that is reading the old snapshot never sees half an
update. Episodes are never deleted, so there is nothing to remove.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import BigInteger, ColumnElement, Select, cast, extract, func, select
from sqlalchemy.orm import Session, aliased, sessionmaker

from service.db import generation
from service.db.engine import reading
from service.db.models import DatasetConfig, Episode, EpisodeFlag, EpisodeMetric, Review
from service.db.rows import fetch_tuples, iter_tuples
from service.mixing import persist
from service.scoring.core import failure_draw
from service.scoring.policy import Policy
from service.scoring.relative import RELATIVE_REASONS

log = logging.getLogger(__name__)

FAILED = "failed_episode"
LOAD_BATCH = 50_000
SAVE_AFTER = 25_000  # changes read since the last save that make it worth saving again
VERDICTS = {"keep": 1, "drop": 2}
EPOCH = np.datetime64("1970-01-01T00:00:00", "us")

# name -> (dtype, value when the database has none)
COLUMNS: dict[str, tuple[Any, Any]] = {
    "id": ("S32", b""),
    "sha256": ("S64", b""),
    "task": (np.int32, 0),
    "embodiment": (np.int32, 0),
    "status": (np.int8, 0),
    "success": (np.int8, -1),  # -1 unknown, 0 failed, 1 succeeded
    "created": (np.int64, 0),  # microseconds since the epoch, UTC
    "length": (np.float64, math.nan),
    "jerk": (np.float64, math.nan),
    "flags": (np.uint64, 0),  # one bit per stored flag reason (Vocab.reasons)
    "verdict": (np.int8, 0),  # 0 none, VERDICTS otherwise
    "fail_u": (np.float64, math.nan),  # kept_failure's draw, for flagged failures only
}

Columns = dict[str, npt.NDArray[Any]]


class Vocab:
    """Append-only string tables: codes stay valid in every snapshot that used them."""

    def __init__(self, names: Iterable[str] = ()) -> None:
        self.names: list[str] = []
        self._codes: dict[str, int] = {}
        self._lock = threading.Lock()  # requests and a refresh may meet a new name together
        for name in names:
            self.code(name)

    def code(self, name: str) -> int:
        c = self._codes.get(name)
        if c is not None:
            return c
        with self._lock:
            c = self._codes.get(name)
            if c is None:
                self._check_room()
                c = len(self.names)
                self.names.append(name)
                self._codes[name] = c
        return c

    def _check_room(self) -> None:
        pass

    def codes(self, values: Sequence[str]) -> npt.NDArray[np.int32]:
        table = {v: self.code(v) for v in set(values)}  # few distinct values, many rows
        return np.fromiter(map(table.__getitem__, values), dtype=np.int32, count=len(values))

    def known(self, names: Iterable[str]) -> list[int]:
        return [self._codes[n] for n in names if n in self._codes]


class Reasons(Vocab):
    def _check_room(self) -> None:
        if len(self.names) >= 64:
            raise RuntimeError("more than 64 distinct flag reasons: the index's bitmask is full")

    def bits(self, names: Iterable[str]) -> int:
        return sum(1 << c for c in self.known(names))


@dataclass(frozen=True)
class Segment:
    """One dataset's episodes, sorted by id; every column has the same length."""

    dataset: str
    cols: Columns
    version: int
    # Derived results kept with the segment they came from (pools by filters, quality).
    memo: dict[Any, Any] = field(default_factory=dict, compare=False, repr=False)

    def __len__(self) -> int:
        return int(self.cols["id"].size)


@dataclass(frozen=True)
class Snapshot:
    generation: int
    segments: dict[str, Segment]
    policies: dict[str, Policy]
    tasks: Vocab
    embodiments: Vocab
    statuses: Vocab
    reasons: Reasons

    def policy(self, dataset: str) -> Policy:
        return self.policies.get(dataset) or Policy()


class EligibilityIndex:
    def __init__(self, save_dir: Path | None = None, *, autosave: bool = True) -> None:
        """`save_dir`: where the index is restored from on first use and saved to — by `save`
        and, with `autosave`, in the background after a full load and every SAVE_AFTER
        changes; None keeps it in memory only."""
        self._lock = threading.Lock()
        self._snapshot: Snapshot | None = None
        self._versions = 0
        self.tasks, self.embodiments, self.statuses = Vocab(), Vocab(), Vocab()
        self.reasons = Reasons((FAILED, *RELATIVE_REASONS))
        self.loads = 0  # full loads, for tests and metrics
        self.restores = 0  # loads from the saved file
        self.refreshed_rows = 0  # rows re-read by incremental refreshes
        self._save_dir = save_dir
        self._token = 0  # the database's token; 0: unknown, never saved
        self._unsaved = 0  # changes read since the file was written
        self._saving = threading.Lock()
        self._autosave = autosave

    def size(self) -> tuple[int, int, int]:
        """(episodes, bytes of columns, generation) of the current snapshot."""
        snap = self._snapshot
        if snap is None:
            return 0, 0, 0
        segs = snap.segments.values()
        nbytes = sum(c.nbytes for seg in segs for c in seg.cols.values())
        return sum(len(seg) for seg in segs), nbytes, snap.generation

    def preload(self, factory: sessionmaker[Session]) -> threading.Thread:
        """Load in a background thread; a request that comes first waits for the load."""

        def run() -> None:
            try:
                with reading(factory) as s:
                    self.snapshot(s)
            except Exception:  # the next request loads it and reports what is wrong
                log.exception("preloading the mixing index failed")

        thread = threading.Thread(target=run, name="mix-index-preload", daemon=True)
        thread.start()
        return thread

    def snapshot(self, session: Session) -> Snapshot:
        """The index as of the generation now committed, refreshed when it moved."""
        gen = generation.current(session)
        current = self._snapshot
        if current is not None and current.generation == gen:
            return current
        with self._lock:
            current = self._snapshot
            if current is not None and current.generation >= gen:
                return current
            if current is None:
                current = self._restore(session, gen)
            # Read at or after `gen`: rows stamped above it are read again next time.
            ids = None if current is None else _changed(session, current.generation)
            batch = self._read(session, ids)
            segments = dict(current.segments) if current is not None and ids is not None else {}
            for name, cols in batch.items():
                old = segments.get(name)
                self._versions += 1
                merged = cols if old is None else _upsert(old.cols, cols)
                segments[name] = Segment(name, merged, self._versions)
            if ids is None:
                self.loads += 1
                self._unsaved = SAVE_AFTER  # a full load is worth keeping
            else:
                self.refreshed_rows += len(ids)
                self._unsaved += len(ids)
            self._snapshot = Snapshot(
                gen,
                segments,
                _policies(session),
                self.tasks,
                self.embodiments,
                self.statuses,
                self.reasons,
            )
            snap = self._snapshot
        if self._autosave and self._unsaved >= SAVE_AFTER and self._save_dir is not None:
            threading.Thread(
                target=self.save, args=(False,), name="mix-index-save", daemon=True
            ).start()
        return snap

    # --- the file ------------------------------------------------------------------------

    def _restore(self, session: Session, gen: int) -> Snapshot | None:
        self._token = generation.current(session, generation.DATABASE_TOKEN)
        if self._save_dir is None or not self._token:
            return None
        vocabs: dict[str, Vocab] = {
            "tasks": self.tasks,
            "embodiments": self.embodiments,
            "statuses": self.statuses,
            "reasons": self.reasons,
        }
        restored = persist.restore(self._save_dir, self._token, gen, vocabs)
        if restored is None:
            return None
        at, by_dataset = restored
        segments = {}
        for name, cols in by_dataset.items():
            self._versions += 1
            segments[name] = Segment(name, cols, self._versions)
        self.restores += 1
        return Snapshot(at, segments, {}, self.tasks, self.embodiments, self.statuses, self.reasons)

    def save(self, wait: bool = True) -> Path | None:
        """Write the current snapshot to `save_dir`, one writer at a time: with `wait` after
        the one in progress, else not at all while one is."""
        if self._save_dir is None or not self._token:
            return None
        if not self._saving.acquire(blocking=wait):
            return None
        try:
            snap = self._snapshot
            if snap is None:
                return None
            self._unsaved = 0
            return persist.save(self._save_dir, snap, self._token)
        except Exception:  # a failed save costs the next start a full load, nothing more
            log.exception("saving the mixing index to %s failed", self._save_dir)
            return None
        finally:
            self._saving.release()

    # --- reading -------------------------------------------------------------------------

    def _read(self, session: Session, ids: list[str] | None) -> dict[str, Columns]:
        """Every episode (ids None), or those in `ids`, by dataset, sorted by id."""
        length, jerk = aliased(EpisodeMetric), aliased(EpisodeMetric)
        query = (
            select(
                Episode.dataset,
                Episode.id,
                Episode.sha256,
                Episode.task,
                Episode.embodiment,
                Episode.status,
                Episode.success,
                _created(session),
                length.value,
                jerk.value,
            )
            # One row per episode: (episode_id, name) is the metrics' primary key.
            .outerjoin(length, (length.episode_id == Episode.id) & (length.name == "length"))
            .outerjoin(jerk, (jerk.episode_id == Episode.id) & (jerk.name == "jerk"))
        )
        if ids is None:  # in batches: 10^6 rows as Python tuples would take ~700 MB at once
            batches = iter_tuples(session, query.order_by(Episode.dataset, Episode.id), LOAD_BATCH)
        else:
            rows = [r for chunk in _chunks(ids) for r in fetch_tuples(session, query.where(chunk))]
            batches = iter([sorted(rows)])
        names = Vocab()
        parts = [self._columns(rows, names) for rows in batches if rows]
        if not parts:
            return {}
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        codes = cols.pop("dataset")
        cuts = (np.flatnonzero(np.diff(codes)) + 1).tolist()  # rows come sorted by dataset
        out: dict[str, Columns] = {}
        for lo, hi in zip([0, *cuts], [*cuts, codes.size], strict=True):
            out[names.names[int(codes[lo])]] = {k: v[lo:hi] for k, v in cols.items()}
        self._flags(session, out, ids)
        self._verdicts(session, out, ids)
        return out

    def _columns(self, rows: Sequence[tuple[Any, ...]], names: Vocab) -> Columns:
        datasets, ids, shas, tasks, embodiments, statuses, success, created, lengths, jerks = zip(
            *rows, strict=True
        )
        cols: Columns = {
            "dataset": names.codes(datasets),
            "id": np.array(ids, dtype="S32"),
            "sha256": np.array(shas, dtype="S64"),
            "task": self.tasks.codes(tasks),
            "embodiment": self.embodiments.codes(embodiments),
            "status": self.statuses.codes(statuses).astype(np.int8),
            "success": _outcomes(success),
            "created": _micros(created),
            "length": np.array(lengths, dtype=np.float64),  # None (no metric) becomes NaN
            "jerk": np.array(jerks, dtype=np.float64),
        }
        for name, (dtype, fill) in COLUMNS.items():
            if name not in cols:
                cols[name] = np.full(len(rows), fill, dtype=dtype)
        return cols

    def _flags(self, session: Session, out: dict[str, Columns], ids: list[str] | None) -> None:
        q = select(Episode.dataset, EpisodeFlag.episode_id, EpisodeFlag.reason).join(
            Episode, Episode.id == EpisodeFlag.episode_id
        )
        failed_bit = np.uint64(1 << self.reasons.code(FAILED))
        for name, pairs in _by_dataset(_rows(session, q, EpisodeFlag.episode_id, ids)).items():
            cols = out.get(name)
            if cols is None:
                continue
            eids, reasons = zip(*pairs, strict=True)
            pos, ok = _positions(cols["id"], eids)
            bit = {r: np.uint64(1 << self.reasons.code(r)) for r in set(reasons)}
            bits = np.fromiter(map(bit.__getitem__, reasons), dtype=np.uint64, count=len(pairs))
            np.bitwise_or.at(cols["flags"], pos[ok], bits[ok])
            failed = np.flatnonzero(cols["flags"] & failed_bit)
            cols["fail_u"][failed] = [failure_draw(e.decode()) for e in cols["id"][failed]]

    def _verdicts(self, session: Session, out: dict[str, Columns], ids: list[str] | None) -> None:
        # In review order; an episode's reviews all fall in one chunk of ids.
        q = select(Review.dataset, Review.episode_id, Review.verdict).order_by(Review.id)
        for name, pairs in _by_dataset(_rows(session, q, Review.episode_id, ids)).items():
            cols = out.get(name)
            if cols is None:
                continue
            latest = dict(pairs)  # in review order: the last verdict wins
            pos, ok = _positions(cols["id"], list(latest))
            codes = np.array([VERDICTS.get(v, 0) for v in latest.values()], dtype=np.int8)
            cols["verdict"][pos[ok]] = codes[ok]


REFRESH_MAX = 50_000  # changed episodes beyond which loading afresh is cheaper
CHUNK = 500  # ids per IN (...) list


def _changed(session: Session, since: int) -> list[str] | None:
    """Ids stamped above `since`, or None when there are so many that a full load is cheaper.

    ORDER BY change_seq with a LIMIT makes every planner walk the change_seq index, even on a
    PostgreSQL table that has not been analysed since a bulk load.
    """
    ids = list(
        session.scalars(
            select(Episode.id)
            .where(Episode.change_seq > since)
            .order_by(Episode.change_seq)
            .limit(REFRESH_MAX + 1)
        )
    )
    return None if len(ids) > REFRESH_MAX else ids


def _chunks(ids: list[str]) -> list[ColumnElement[bool]]:
    return [Episode.id.in_(ids[lo : lo + CHUNK]) for lo in range(0, len(ids), CHUNK)]


def _rows(
    session: Session, q: Select[*tuple[Any, ...]], key: Any, ids: list[str] | None
) -> list[tuple[Any, ...]]:
    """`q`'s rows, for every episode or only for `ids` (looked up by `key`, chunk by chunk)."""
    if ids is None:
        return fetch_tuples(session, q)
    return [
        row
        for lo in range(0, len(ids), CHUNK)
        for row in fetch_tuples(session, q.where(key.in_(ids[lo : lo + CHUNK])))
    ]


def _outcomes(values: Sequence[Any]) -> npt.NDArray[np.int8]:
    """success as -1 (unknown), 0 or 1; None becomes NaN on the way."""
    as_float = np.array(values, dtype=np.float64)
    return np.where(np.isnan(as_float), -1, as_float != 0).astype(np.int8)


def _by_dataset(rows: Sequence[tuple[Any, ...]]) -> dict[str, list[tuple[Any, Any]]]:
    out: dict[str, list[tuple[Any, Any]]] = {}
    for dataset, eid, value in rows:
        out.setdefault(dataset, []).append((eid, value))
    return out


def _positions(sorted_ids: npt.NDArray[Any], ids: Sequence[str]) -> tuple[Any, Any]:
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


def _upsert(old: Columns, new: Columns) -> Columns:
    """`old` with `new`'s rows replacing those of the same id and the rest inserted in order."""
    pos = np.searchsorted(old["id"], new["id"])
    hit = pos < old["id"].size
    hit[hit] = old["id"][pos[hit]] == new["id"][hit]
    out: Columns = {}
    for name, col in old.items():
        col = col.copy()  # copy-on-write: readers of the old snapshot keep their arrays
        col[pos[hit]] = new[name][hit]
        if not hit.all():
            col = np.insert(col, pos[~hit], new[name][~hit])
        out[name] = col
    return out


def _policies(session: Session) -> dict[str, Policy]:
    rows = session.execute(select(DatasetConfig.name, DatasetConfig.policy)).all()
    return {name: Policy.model_validate(policy or {}) for name, policy in rows}

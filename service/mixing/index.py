"""The eligibility index: what a mix reads of every episode, as numpy columns per dataset.

One index lives in each API process. The first mix loads it (one read of the episodes, their
length and jerk, flags and verdicts); after that each request reads the eligibility generation
and, when it moved, only the episodes stamped above the generation the index holds
(`episodes.change_seq`, see service/db/generation.py). So a mix after an upload or a review reads
a handful of rows, not 10^6.

Segments are immutable: a refresh builds new ones for the datasets that changed and swaps the
snapshot in one assignment, so a request that is reading the old snapshot never sees half an
update. An episode that left a dataset (moved or deleted, service/episodes/editing.py) is
dropped from that dataset's segment first: the audit trail says which, stamped like the rest.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from service.db import generation
from service.db.engine import reading
from service.db.generation import Marks
from service.db.models import DatasetConfig
from service.mixing import memo, persist, reads
from service.mixing.columns import CODED, FAILED, Columns, Reasons, Vocab
from service.scoring.policy import Policy
from service.scoring.relative import RELATIVE_REASONS

log = logging.getLogger(__name__)

SAVE_AFTER = 25_000  # changes read since the last save that make it worth saving again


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
    generation: int  # the sum of `marks`: moves whenever they do
    marks: Marks  # each eligibility row's value it was read at
    segments: dict[str, Segment]
    policies: dict[str, Policy]
    tasks: Vocab
    embodiments: Vocab
    statuses: Vocab
    reasons: Reasons
    robots: Vocab
    operators: Vocab

    def policy(self, dataset: str) -> Policy:
        return self.policies.get(dataset) or Policy()

    def vocab(self, column: str) -> Vocab:
        """The names a coded column's values index (CODED)."""
        vocab: Vocab = getattr(self, CODED[column])
        return vocab


class EligibilityIndex:
    def __init__(self, save_dir: Path | None = None, *, autosave: bool = True) -> None:
        """`save_dir`: where the index is restored from on first use and saved to — by `save`
        and, with `autosave`, in the background after a full load and every SAVE_AFTER
        changes; None keeps it in memory only."""
        self._lock = threading.Lock()
        self._snapshot: Snapshot | None = None
        self._versions = 0
        self.tasks, self.embodiments, self.statuses = Vocab(), Vocab(), Vocab()
        self.robots, self.operators = Vocab(), Vocab()
        self.reasons = Reasons((FAILED, *RELATIVE_REASONS))
        self._reader = reads.Reader(self._vocabs(), self.statuses, self.reasons)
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

    def loaded(self, session: Session) -> Snapshot | None:
        """`snapshot` once a full load has happened (or is restored), else None at once:
        for readers that can do without the index rather than wait for its first load."""
        return None if self._snapshot is None else self.snapshot(session)

    def snapshot(self, session: Session) -> Snapshot:
        """The index as of the generation now committed, refreshed when it moved."""
        marks = generation.marks(session)
        gen = sum(marks)
        current = self._snapshot
        if current is not None and current.generation == gen:
            return current
        with self._lock:
            current = self._snapshot
            # Two reads of the marks compare the same by sum as row by row (generation.py).
            if current is not None and current.generation >= gen:
                return current
            if current is None:
                current = self._restore(session, marks)
            # Read at or after `marks`: rows stamped above them are read again next time.
            ids = (
                None
                if current is None
                else reads.changed(
                    session,
                    current.marks,
                    marks,
                    reads.refresh_limit(sum(len(seg) for seg in current.segments.values())),
                )
            )
            batch = self._reader.read(session, ids)
            segments = dict(current.segments) if current is not None and ids is not None else {}
            if current is not None and ids is not None:
                for name, left in reads.departures(session, current.marks, marks).items():
                    old = segments.pop(name, None)
                    kept = None if old is None else _drop(old.cols, left)
                    if kept is not None and kept["id"].size:  # a dataset left empty goes
                        self._versions += 1
                        segments[name] = Segment(name, kept, self._versions)
            for name, cols in batch.items():
                old = segments.get(name)
                self._versions += 1
                merged = cols if old is None else _upsert(old.cols, cols)
                segments[name] = Segment(name, merged, self._versions)
                if old is not None:
                    memo.carry(old, segments[name])
            if ids is None:
                self.loads += 1
                self._unsaved = SAVE_AFTER  # a full load is worth keeping
            else:
                self.refreshed_rows += len(ids)
                self._unsaved += len(ids)
            self._snapshot = self._make(marks, segments, _policies(session))
            snap = self._snapshot
        if self._autosave and self._unsaved >= SAVE_AFTER and self._save_dir is not None:
            threading.Thread(
                target=self.save, args=(False,), name="mix-index-save", daemon=True
            ).start()
        return snap

    # --- the file ------------------------------------------------------------------------

    def _restore(self, session: Session, marks: generation.Marks) -> Snapshot | None:
        self._token = generation.current(session, generation.DATABASE_TOKEN)
        if self._save_dir is None or not self._token:
            return None
        vocabs: dict[str, Vocab] = {
            **self._vocabs(),
            "statuses": self.statuses,
            "reasons": self.reasons,
        }
        restored = persist.restore(self._save_dir, self._token, marks, vocabs)
        if restored is None:
            return None
        at, by_dataset = restored
        segments = {}
        for name, cols in by_dataset.items():
            self._versions += 1
            segments[name] = Segment(name, cols, self._versions)
        self.restores += 1
        return self._make(at, segments, {})

    def _vocabs(self) -> dict[str, Vocab]:
        return {name: getattr(self, name) for name in CODED.values()}

    def _make(
        self, marks: generation.Marks, segments: dict[str, Segment], policies: dict[str, Policy]
    ) -> Snapshot:
        return Snapshot(
            sum(marks),
            marks,
            segments,
            policies,
            self.tasks,
            self.embodiments,
            self.statuses,
            self.reasons,
            self.robots,
            self.operators,
        )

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


def _drop(cols: Columns, ids: list[str]) -> Columns:
    keep = ~np.isin(cols["id"], np.array(ids, dtype="S32"))
    return cols if keep.all() else {name: col[keep] for name, col in cols.items()}


def _upsert(old: Columns, new: Columns) -> Columns:
    """`old` with `new`'s rows replacing those of the same id and the rest inserted in order.
    A column the rows leave as it was is `old`'s own array, not a copy: a review changes only
    the verdicts, and copying a large dataset's every column took most of a refresh."""
    pos = np.searchsorted(old["id"], new["id"])
    hit = pos < old["id"].size
    hit[hit] = old["id"][pos[hit]] == new["id"][hit]
    out: Columns = {}
    for name, col in old.items():
        if hit.all() and _same(col[pos], new[name]):
            out[name] = col
            continue
        col = col.copy()  # copy-on-write: readers of the old snapshot keep their arrays
        col[pos[hit]] = new[name][hit]
        if not hit.all():
            col = np.insert(col, pos[~hit], new[name][~hit])
        out[name] = col
    return out


def _same(a: Any, b: Any) -> bool:
    return bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))


def _policies(session: Session) -> dict[str, Policy]:
    rows = session.execute(select(DatasetConfig.name, DatasetConfig.policy)).all()
    return {name: Policy.model_validate(policy or {}) for name, policy in rows}

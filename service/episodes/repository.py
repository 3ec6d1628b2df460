"""Episode queries. Services call these inside a transaction; nothing here commits."""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
from sqlalchemy import (
    ColumnElement,
    Float,
    Select,
    bindparam,
    cast,
    delete,
    func,
    null,
    select,
    update,
)
from sqlalchemy.orm import Session, aliased

from service.db import generation
from service.db.models import (
    Episode,
    EpisodeFlag,
    EpisodeMetric,
    EpisodeVector,
    IdempotencyRecord,
    Review,
)
from service.db.types import utcnow
from service.errors import NotFound
from service.scoring.registry import Flag, ScoreResult


def by_sha(session: Session, sha256: str) -> Episode | None:
    return session.scalar(_by_sha(), {"b_sha": sha256})


@cache
def _by_sha() -> Select[Episode]:
    # Built once: every upload asks, and building the statement cost more than running it.
    return select(Episode).where(Episode.sha256 == bindparam("b_sha"))


def by_shas(session: Session, hashes: Sequence[str]) -> dict[str, Episode]:
    """sha256 → the episode holding those bytes, for the hashes any episode holds."""
    found: dict[str, Episode] = {}
    for lo in range(0, len(hashes), 500):
        part = hashes[lo : lo + 500]
        found.update(
            (e.sha256, e) for e in session.scalars(select(Episode).where(Episode.sha256.in_(part)))
        )
    return found


def idempotency_record(session: Session, api_key_id: str, key: str) -> IdempotencyRecord | None:
    return session.get(IdempotencyRecord, (api_key_id, key))


def flags_of(session: Session, episode_ids: Sequence[str]) -> dict[str, list[EpisodeFlag]]:
    out: dict[str, list[EpisodeFlag]] = {i: [] for i in episode_ids}
    if episode_ids:
        rows = session.scalars(
            select(EpisodeFlag)
            .where(EpisodeFlag.episode_id.in_(episode_ids))
            .order_by(EpisodeFlag.episode_id, EpisodeFlag.reason)
        )
        for f in rows:
            out[f.episode_id].append(f)
    return out


def verdicts_of(session: Session, episode_ids: Sequence[str]) -> dict[str, str]:
    """The latest curator verdict of each reviewed episode among `episode_ids`."""
    if not episode_ids:
        return {}
    rows = session.execute(
        select(Review.episode_id, Review.verdict)
        .where(Review.episode_id.in_(episode_ids))
        .order_by(Review.id)
    ).all()
    return {eid: verdict for eid, verdict in rows}


def vectors_of(session: Session, episode_id: str) -> dict[str, np.ndarray]:
    rows = session.execute(
        select(EpisodeVector.name, EpisodeVector.data).where(EpisodeVector.episode_id == episode_id)
    ).all()
    return {name: np.frombuffer(data, dtype="<f8") for name, data in rows}


def known_reasons(session: Session) -> set[str]:
    return set(session.scalars(select(EpisodeFlag.reason).distinct()))


def metrics_of(session: Session, episode_ids: Sequence[str]) -> dict[str, list[EpisodeMetric]]:
    out: dict[str, list[EpisodeMetric]] = {i: [] for i in episode_ids}
    if not episode_ids:
        return out
    rows = session.scalars(
        select(EpisodeMetric)
        .where(EpisodeMetric.episode_id.in_(episode_ids))
        .order_by(EpisodeMetric.episode_id, EpisodeMetric.name)
    )
    for m in rows:
        out[m.episode_id].append(m)
    return out


def _finite(value: float | None) -> float | None:
    # NaN and ±Inf do not survive JSON or every database; a missing value is None.
    return value if value is not None and math.isfinite(value) else None


def store_result(
    session: Session,
    episode_id: str,
    dataset: str,
    scorer: str,
    version: str,
    result: ScoreResult,
    *,
    replace: bool = True,
) -> None:
    """Replace this scorer's metrics, flags and vectors for the episode. `replace=False`: the
    episode was never scored, so there is nothing to delete (three statements less on the
    ingest path)."""
    if replace:
        delete_results(session, episode_id, scorer)
    rows = ResultRows()
    rows.add(episode_id, dataset, scorer, version, result)
    rows.insert(session)


def delete_results(session: Session, episode_id: str, scorer: str) -> None:
    for table in (EpisodeMetric, EpisodeFlag, EpisodeVector):
        session.execute(delete(table).where(table.episode_id == episode_id, table.scorer == scorer))


@dataclass
class ResultRows:
    """Scorers' results as rows, gathered over several scorers and episodes and inserted with
    one executemany per table (a worker finishes a batch of jobs in one transaction). Rows are
    tuples in `_COLUMNS` order and go to the driver as they are: Core's per-row parameter
    handling cost more than the insert itself at ~60 rows an episode."""

    metrics: list[tuple[Any, ...]] = field(default_factory=list)
    flags: list[tuple[Any, ...]] = field(default_factory=list)
    vectors: list[tuple[Any, ...]] = field(default_factory=list)

    def add(
        self, episode_id: str, dataset: str, scorer: str, version: str, result: ScoreResult
    ) -> None:
        self.metrics += [
            (episode_id, name, _finite(value), scorer, version, dataset)
            for name, value in result.metrics.items()
        ]
        self.flags += [
            (
                episode_id,
                f.reason,
                _finite(f.value),
                _finite(f.threshold),
                f.detail,
                scorer,
                version,
            )
            for f in _dedupe(result.flags)
        ]
        self.vectors += [
            (episode_id, name, np.asarray(values, dtype="<f8").tobytes(), scorer, dataset)
            for name, values in result.vectors.items()
        ]

    def insert(self, session: Session) -> None:
        conn = session.connection()
        mark = "?" if conn.dialect.paramstyle == "qmark" else "%s"
        for model, rows in (
            (EpisodeMetric, self.metrics),
            (EpisodeFlag, self.flags),
            (EpisodeVector, self.vectors),
        ):
            if rows:
                columns = _COLUMNS[model]
                sql = (
                    f"INSERT INTO {model.__tablename__} ({', '.join(columns)}) "
                    f"VALUES ({', '.join([mark] * len(columns))})"
                )
                conn.exec_driver_sql(sql, rows)


# The order of ResultRows' tuples: every column of each table (tests/test_result_rows.py).
_COLUMNS: dict[type[Any], tuple[str, ...]] = {
    EpisodeMetric: ("episode_id", "name", "value", "scorer", "scorer_version", "dataset"),
    EpisodeFlag: (
        "episode_id",
        "reason",
        "value",
        "threshold",
        "detail",
        "scorer",
        "scorer_version",
    ),
    EpisodeVector: ("episode_id", "name", "data", "scorer", "dataset"),
}


def clear_results(session: Session, episode_id: str) -> None:
    """An episode that cannot be scored keeps no metrics from an earlier scoring."""
    for table in (EpisodeMetric, EpisodeFlag, EpisodeVector):
        session.execute(delete(table).where(table.episode_id == episode_id))
    session.connection().execute(
        update(Episode)
        .where(Episode.id == episode_id)
        .values(length=None, jerk=None, duration=None)
    )


def _dedupe(flags: Sequence[Flag]) -> list[Flag]:
    seen: dict[str, Flag] = {}
    for f in flags:
        seen.setdefault(f.reason, f)
    return list(seen.values())


def relabel(session: Session, episode_id: str, labels: dict[str, Any]) -> None:
    """Apply labels re-derived on rescore (task, success, embodiment, robot id, operator) and
    say where they came from; eligibility follows through the mark_scored bump."""
    episode = session.get(Episode, episode_id)
    if episode is None:
        return
    for name in ("task", "success", "embodiment", "robot_id", "operator"):
        setattr(episode, name, labels[name])
    extra = dict(episode.extra or {})
    extra["label_sources"] = labels["sources"]
    if labels["notes"]:
        extra["label_notes"] = labels["notes"]
    else:
        extra.pop("label_notes", None)
    episode.extra = extra
    session.flush()


def mark_scored(
    session: Session,
    episode_id: str,
    decoding: dict[str, Any] | None = None,
    cameras: int | None = None,
) -> None:
    mark_scored_many(session, [Scored(episode_id, decoding, cameras)])


@dataclass(frozen=True)
class Scored:
    """What a scoring leaves on the episode's own row."""

    episode_id: str
    decoding: dict[str, Any] | None = None
    cameras: int | None = None
    length: float | None = None  # the `length` metric
    jerk: float | None = None  # the `jerk_per_s3` metric (JERK_METRIC)
    duration: float | None = None  # the `duration_s` metric


def mark_scored_many(session: Session, episodes: Sequence[Scored]) -> None:
    # One statement: the status, what the scoring found and the eligibility stamp. Last in
    # its transaction (service/jobs/worker.py), so the counter's lock lasts only the commit.
    generation.bump_each(
        session,
        [
            {
                "id": e.episode_id,
                "decoding": e.decoding,
                "cameras": e.cameras,
                "length": _finite(e.length),
                "jerk": _finite(e.jerk),
                "duration": _finite(e.duration),
            }
            for e in episodes
        ],
        status="scored",
        error=None,
        scored_at=utcnow(),
    )


@dataclass(frozen=True)
class EpisodeFilter:
    dataset: Sequence[str] = ()
    status: Sequence[str] = ()
    embodiment: Sequence[str] = ()
    robot_id: Sequence[str] = ()
    task: str | None = None
    success: bool | None = None
    success_unknown: bool = False
    created_after: dt.datetime | None = None
    created_before: dt.datetime | None = None
    flags: ColumnElement[bool] | None = None  # from datasets.statistics.flag_condition
    flagged: bool = True
    reviewed: bool | None = None  # True: has a curator's verdict; False: has none
    sha256: Sequence[str] = ()
    ids: Sequence[str] = ()


SORTABLE_METRICS = ("quality", "jerk", "length")


def encode_cursor(sort: str, episode: Episode, value: float | None) -> str:
    return episode.id if sort == "created" else f"{value!r}|{episode.id}"


def list_page(
    session: Session,
    f: EpisodeFilter,
    *,
    after: str | None,
    limit: int,
    sort: str = "created",
) -> list[tuple[Episode, float | None]]:
    """Keyset pagination, stable while new episodes arrive: on the time-ordered id, or on
    (metric value, id) ascending for `sort` in SORTABLE_METRICS (scored episodes only)."""
    m = aliased(EpisodeMetric)
    q: Select[Episode, float | None]
    if sort == "created":
        # A typed NULL: PostgreSQL would otherwise send an untyped (text) column.
        q = select(Episode, cast(null(), Float))
    else:
        q = (
            select(Episode, m.value)
            .join(m, (m.episode_id == Episode.id) & (m.name == sort))
            .where(m.value.is_not(None))
        )
    if f.dataset:
        q = q.where(Episode.dataset.in_(f.dataset))
    if f.status:
        q = q.where(Episode.status.in_(f.status))
    if f.embodiment:
        q = q.where(Episode.embodiment.in_(f.embodiment))
    if f.robot_id:
        q = q.where(Episode.robot_id.in_(f.robot_id))
    if f.task is not None:
        q = q.where(Episode.task == f.task)
    if f.success is not None:
        q = q.where(Episode.success.is_(f.success))
    if f.success_unknown:
        q = q.where(Episode.success.is_(None))
    if f.created_after is not None:
        q = q.where(Episode.created_at >= f.created_after)
    if f.created_before is not None:
        q = q.where(Episode.created_at < f.created_before)
    if f.flags is not None:
        q = q.where(f.flags if f.flagged else ~f.flags)
    if f.sha256:
        q = q.where(Episode.sha256.in_(f.sha256))
    if f.ids:
        q = q.where(Episode.id.in_(f.ids))
    if f.reviewed is not None:
        has_review = select(Review.id).where(Review.episode_id == Episode.id).exists()
        q = q.where(has_review if f.reviewed else ~has_review)
    if sort == "created":
        if after is not None:
            q = q.where(Episode.id > after)
        q = q.order_by(Episode.id)
    else:
        if after is not None:
            value_text, _, after_id = after.partition("|")
            try:
                value = float(value_text)
            except ValueError:
                raise ValueError(f"cursor {after!r} is not from a sort={sort} page") from None
            q = q.where((m.value > value) | ((m.value == value) & (Episode.id > after_id)))
        q = q.order_by(m.value, Episode.id)
    return [(e, v) for e, v in session.execute(q.limit(limit)).all()]


def totals(session: Session) -> tuple[int, int]:
    n, size = session.execute(
        select(func.count(Episode.id), func.coalesce(func.sum(Episode.size_bytes), 0))
    ).one()
    return int(n), int(size)


def require(session: Session, episode_id: str) -> Episode:
    """The episode, or a 404 naming it: the one load-or-404 of the episodes table."""
    episode = session.get(Episode, episode_id)
    if episode is None:
        raise NotFound(f"no episode {episode_id!r}")
    return episode


def ids_by_sha(session: Session, hashes: Sequence[str]) -> dict[str, str]:
    """sha256 -> episode id, for the hashes that are stored."""
    rows = session.execute(select(Episode.sha256, Episode.id).where(Episode.sha256.in_(hashes)))
    return {sha: eid for sha, eid in rows}

"""Queue operations. Every state change is one guarded UPDATE, so two workers cannot both win.

A job is `queued` -> `running` (leased by one worker) -> `done` | `failed`, or back to `queued`
with a backoff after a transient error. A worker that dies stops renewing its lease; once the
lease expires the job can be claimed again, until `max_attempts` claims have been spent, after
which the reaper fails it and the episode shows why.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

from sqlalchemy import (
    ColumnElement,
    Executable,
    and_,
    bindparam,
    func,
    insert,
    literal,
    or_,
    select,
    update,
)
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import Episode, Job
from service.db.types import UTCDateTime, utcnow
from service.jobs import doorbell


@dataclass(frozen=True)
class Claimed:
    id: int
    episode_id: str  # "" for a job about no one episode (see `kind`, `payload`)
    attempts: int
    max_attempts: int
    started_at: dt.datetime | None = None
    kind: str = "score"
    payload: dict[str, Any] | None = None


def enqueue(session: Session, episode_id: str, *, max_attempts: int, kind: str = "score") -> None:
    enqueue_many(session, [episode_id], max_attempts=max_attempts, kind=kind)


def enqueue_many(
    session: Session, episode_ids: Sequence[str], *, max_attempts: int, kind: str = "score"
) -> None:
    """A queued job for each episode, in one executemany."""
    # A Core insert: nobody reads the job back in this transaction (it is on every upload).
    session.flush()  # the episodes they name must exist first
    now = utcnow()
    common = {"kind": kind, "state": "queued", "attempts": 0, "max_attempts": max_attempts}
    common |= {"run_after": now, "created_at": now}
    rows = [{"episode_id": episode_id, **common} for episode_id in episode_ids]
    if rows:
        session.connection().execute(_enqueue_stmt(), rows)
        doorbell.queued(session, len(rows))


@cache
def _enqueue_stmt() -> Executable:
    return insert(Job)


def enqueue_task(session: Session, kind: str, payload: dict[str, Any], *, max_attempts: int) -> Job:
    """A job about no one episode (learning a weight set): its input is `payload`."""
    job = Job(
        episode_id=None, kind=kind, payload=payload, state="queued", max_attempts=max_attempts
    )
    session.add(job)
    session.flush()
    doorbell.queued(session)
    return job


def get(session: Session, job_id: int) -> Job | None:
    return session.get(Job, job_id)


def set_result(session: Session, job_id: int, result: dict[str, Any]) -> None:
    session.execute(update(Job).where(Job.id == job_id).values(result=result))


# The statements every claim, lease renewal and finish runs are built once, with bound
# parameters, and reused: building one and computing its cache key cost ~0.2 ms each, about a
# fifth of a worker's CPU per job where each batch holds one job (a worker keeping up with its
# uploads). Bound names differ from the columns': SQLAlchemy reserves those in UPDATE ... SET.


def _claimable(now: Any) -> ColumnElement[bool]:
    return or_(
        and_(Job.state == "queued", Job.run_after <= now),
        and_(Job.state == "running", Job.lease_expires_at < now, Job.attempts < Job.max_attempts),
    )


@cache
def _probe() -> Executable:
    return select(Job.id).where(_claimable(bindparam("b_now"))).limit(1)


def has_claimable(session: Session) -> bool:
    """A read-only probe, so idle workers do not take the write lock just to find nothing."""
    return session.connection().scalar(_probe(), {"b_now": utcnow()}) is not None


def claim(session: Session, worker: str, lease_s: float) -> Claimed | None:
    got = claim_many(session, worker, lease_s, 1)
    return got[0] if got else None


def claim_many(session: Session, worker: str, lease_s: float, limit: int) -> list[Claimed]:
    """The oldest claimable job and, when it scores an episode, up to `limit - 1` more scoring
    jobs after it: one lease, one status change and one eligibility bump for all of them.

    Only scoring jobs are batched; a weight-set or export job is claimed alone, so a batch
    never waits behind one.
    """
    now = utcnow()
    params = {
        "b_now": now,
        "b_worker": worker,
        "b_until": now + dt.timedelta(seconds=lease_s),
        "b_after": 0,
        "b_limit": 1,
    }
    postgres = session.get_bind().dialect.name == "postgresql"
    first = _claim(session, _claim_stmt(postgres, more=False), params, now)
    if limit > 1 and first and first[0].kind == "score":
        params |= {"b_after": first[0].id, "b_limit": limit - 1}
        first += _claim(session, _claim_stmt(postgres, more=True), params, now)
    episodes = [c.episode_id for c in first if c.episode_id]
    if episodes:
        generation.bump(session, episodes, status="scoring")
    return first


@cache
def _claim_stmt(postgres: bool, *, more: bool) -> Executable:
    """The oldest claimable jobs (`more`: scoring jobs after `b_after`) leased to `b_worker`."""
    where = _claimable(bindparam("b_now"))
    if more:
        where = and_(where, Job.kind == "score", Job.id > bindparam("b_after"))
    pick = select(Job.id).where(where).order_by(Job.id).limit(bindparam("b_limit"))
    if postgres:
        pick = pick.with_for_update(skip_locked=True)
    return (
        update(Job)
        .where(Job.id.in_(pick.scalar_subquery()))
        .values(
            state="running",
            worker=bindparam("b_worker"),
            attempts=Job.attempts + 1,
            lease_expires_at=bindparam("b_until"),
            started_at=bindparam("b_now"),
        )
        .returning(Job.id, Job.episode_id, Job.attempts, Job.max_attempts, Job.kind, Job.payload)
    )


def _claim(
    session: Session, stmt: Executable, params: dict[str, Any], now: dt.datetime
) -> list[Claimed]:
    rows = session.connection().execute(stmt, params).all()
    out = [
        Claimed(r.id, r.episode_id or "", r.attempts, r.max_attempts, now, r.kind, r.payload)
        for r in rows
    ]
    return sorted(out, key=lambda c: c.id)


def renew(session: Session, job_id: int, worker: str, lease_s: float) -> bool:
    """Extend our lease; False means it was lost (expired and taken, or finished elsewhere)."""
    return renew_many(session, [job_id], worker, lease_s) == 1


def renew_many(session: Session, job_ids: Sequence[int], worker: str, lease_s: float) -> int:
    """Extend our leases; returns how many are still ours."""
    until = utcnow() + dt.timedelta(seconds=lease_s)
    params = {"b_ids": list(job_ids), "b_worker": worker, "b_until": until}
    return int(session.connection().execute(_renew_stmt(), params).rowcount)


def _ours() -> ColumnElement[bool]:
    return and_(
        Job.id.in_(bindparam("b_ids", expanding=True)),
        Job.state == "running",
        Job.worker == bindparam("b_worker"),
    )


@cache
def _renew_stmt() -> Executable:
    return update(Job).where(_ours()).values(lease_expires_at=bindparam("b_until"))


@cache
def _complete_stmt() -> Executable:
    return (
        update(Job)
        .where(_ours())
        .values(
            state="done",
            last_error=None,
            finished_at=bindparam("b_now"),
            duration_s=bindparam("b_duration"),
            lease_expires_at=None,
        )
        .returning(Job.id)
    )


def complete_many(
    session: Session, job_ids: Sequence[int], worker: str, started_at: dt.datetime | None
) -> set[int]:
    """Mark jobs claimed together done; returns the ids still ours (the others' leases passed
    to another worker, whose results stand)."""
    now = utcnow()
    duration = (now - started_at).total_seconds() if started_at else None
    params = {"b_ids": list(job_ids), "b_worker": worker, "b_now": now, "b_duration": duration}
    rows = session.connection().execute(_complete_stmt(), params).all()
    return {r.id for r in rows}


def _finish(
    session: Session,
    job_id: int,
    worker: str,
    started_at: dt.datetime | None = None,
    **values: object,
) -> bool:
    now = utcnow()
    # Duration in Python rather than SQL: date arithmetic differs between SQLite and PostgreSQL.
    if started_at is None:
        started_at = session.scalar(select(Job.started_at).where(Job.id == job_id))
    duration = (now - started_at).total_seconds() if started_at else None
    result = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state == "running", Job.worker == worker)
        .values(finished_at=now, duration_s=duration, lease_expires_at=None, **values)
    )
    return bool(result.rowcount)  # type: ignore[attr-defined]


def complete(
    session: Session, job_id: int, worker: str, started_at: dt.datetime | None = None
) -> bool:
    return _finish(session, job_id, worker, started_at, state="done", last_error=None)


def fail(
    session: Session, claimed: Claimed, worker: str, error: str, *, permanent: bool
) -> Literal["retry", "failed", "lost"]:
    """Retry with backoff while attempts remain (unless permanent); else fail the episode.

    "lost" means the lease had already passed to another worker: nothing was changed.
    """
    if not permanent and claimed.attempts < claimed.max_attempts:
        backoff = dt.timedelta(seconds=min(300.0, 2.0**claimed.attempts))
        result = session.execute(
            update(Job)
            .where(Job.id == claimed.id, Job.state == "running", Job.worker == worker)
            .values(
                state="queued",
                last_error=error,
                run_after=utcnow() + backoff,
                lease_expires_at=None,
                worker=None,
            )
        )
        if not result.rowcount:  # type: ignore[attr-defined]
            return "lost"
        if claimed.episode_id:  # the status in the stamp's UPDATE: the counter's lock first
            generation.bump(session, [claimed.episode_id], status="queued")
        return "retry"
    if not _finish(
        session, claimed.id, worker, claimed.started_at, state="failed", last_error=error
    ):
        return "lost"
    if claimed.episode_id:
        generation.bump(session, [claimed.episode_id], status="failed", error=error)
    return "failed"


def reap(session: Session) -> int:
    """Fail jobs whose lease expired with no attempts left; returns how many."""
    now = utcnow()
    # Locked up front, before the counter (the lock order of service/db/generation.py), and
    # skipping a job a worker is finishing right now: locking it later, with the counter held,
    # could deadlock with that worker, which holds the job and waits for the counter.
    dead = session.execute(
        select(Job.id, Job.episode_id, Job.attempts)
        .where(Job.state == "running", Job.lease_expires_at < now, Job.attempts >= Job.max_attempts)
        .with_for_update(skip_locked=True)
    ).all()
    for job_id, episode_id, attempts in dead:
        error = (
            f"scoring did not finish in {attempts} attempts: the worker's lease expired each "
            "time (the worker was killed or hung)"
        )
        result = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.state == "running", Job.lease_expires_at < now)
            .values(state="failed", last_error=error, finished_at=now, lease_expires_at=None)
        )
        if result.rowcount and episode_id is not None:  # type: ignore[attr-defined]
            generation.bump(session, [episode_id], status="failed", error=error)
    return len(dead)


def lock_jobs_of(session: Session, episode_id: str) -> None:
    """Lock the episode's job rows (PostgreSQL; SQLite's writers take turns anyway)."""
    session.execute(select(Job.id).where(Job.episode_id == episode_id).with_for_update()).all()


def counts_by_state(session: Session) -> dict[str, int]:
    rows = session.execute(select(Job.state, func.count()).group_by(Job.state)).all()
    return {state: int(n) for state, n in rows}


def pending(session: Session) -> int:
    return int(
        session.scalar(
            select(func.count()).where(Job.state.in_(("queued", "running"))).select_from(Job)
        )
        or 0
    )


def enqueue_rescore(
    session: Session,
    *,
    max_attempts: int,
    dataset: str | None = None,
    episode_ids: Sequence[str] | None = None,
) -> int:
    """Queue a scoring job for every episode (of `dataset`, or among `episode_ids`) without
    one already queued.

    A job that is running now may be using the old policy, so it does not count: the new job
    runs after it and its result stands.
    """
    now = utcnow()
    pending = select(Job.id).where(Job.episode_id == Episode.id, Job.state == "queued").exists()
    source = select(
        Episode.id,
        literal("score"),
        literal("queued"),
        literal(0),
        literal(max_attempts),
        literal(now, UTCDateTime),
        literal(now, UTCDateTime),
    ).where(~pending, Episode.status.in_(("scored", "failed", "queued", "scoring")))
    if dataset is not None:
        source = source.where(Episode.dataset == dataset)
    if episode_ids is not None:
        source = source.where(Episode.id.in_(list(episode_ids)))
    # RETURNING, because drivers disagree on rowcount for INSERT ... SELECT (psycopg: -1).
    result = session.execute(
        insert(Job)
        .from_select(
            ["episode_id", "kind", "state", "attempts", "max_attempts", "run_after", "created_at"],
            source,
        )
        .returning(Job.id)
    )
    queued = len(result.all())
    if queued:
        doorbell.queued(session, queued)
    return queued

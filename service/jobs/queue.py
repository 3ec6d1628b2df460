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
from typing import Any, Literal

from sqlalchemy import ColumnElement, and_, func, insert, literal, or_, select, update
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import Episode, Job
from service.db.types import UTCDateTime, utcnow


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
    # A Core insert: nobody reads the job back in this transaction (it is on every upload).
    session.flush()  # the episode it names must exist first
    now = utcnow()
    session.connection().execute(
        insert(Job).values(
            episode_id=episode_id,
            kind=kind,
            state="queued",
            attempts=0,
            max_attempts=max_attempts,
            run_after=now,
            created_at=now,
        )
    )


def enqueue_task(session: Session, kind: str, payload: dict[str, Any], *, max_attempts: int) -> Job:
    """A job about no one episode (learning a weight set): its input is `payload`."""
    job = Job(
        episode_id=None, kind=kind, payload=payload, state="queued", max_attempts=max_attempts
    )
    session.add(job)
    session.flush()
    return job


def get(session: Session, job_id: int) -> Job | None:
    return session.get(Job, job_id)


def set_result(session: Session, job_id: int, result: dict[str, Any]) -> None:
    session.execute(update(Job).where(Job.id == job_id).values(result=result))


def _claimable(now: dt.datetime) -> ColumnElement[bool]:
    return or_(
        and_(Job.state == "queued", Job.run_after <= now),
        and_(Job.state == "running", Job.lease_expires_at < now, Job.attempts < Job.max_attempts),
    )


def has_claimable(session: Session) -> bool:
    """A read-only probe, so idle workers do not take the write lock just to find nothing."""
    return session.scalar(select(Job.id).where(_claimable(utcnow())).limit(1)) is not None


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
    first = _claim(session, worker, lease_s, now, _claimable(now), 1)
    if limit > 1 and first and first[0].kind == "score":
        more = and_(_claimable(now), Job.kind == "score", Job.id > first[0].id)
        first += _claim(session, worker, lease_s, now, more, limit - 1)
    episodes = [c.episode_id for c in first if c.episode_id]
    if episodes:
        generation.bump(session, episodes, status="scoring")
    return first


def _claim(
    session: Session,
    worker: str,
    lease_s: float,
    now: dt.datetime,
    where: ColumnElement[bool],
    limit: int,
) -> list[Claimed]:
    pick = select(Job.id).where(where).order_by(Job.id).limit(limit)
    if session.get_bind().dialect.name == "postgresql":
        pick = pick.with_for_update(skip_locked=True)
    rows = session.execute(
        update(Job)
        .where(Job.id.in_(pick.scalar_subquery()))
        .values(
            state="running",
            worker=worker,
            attempts=Job.attempts + 1,
            lease_expires_at=now + dt.timedelta(seconds=lease_s),
            started_at=now,
        )
        .returning(Job.id, Job.episode_id, Job.attempts, Job.max_attempts, Job.kind, Job.payload)
        .execution_options(synchronize_session=False)
    ).all()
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
    result = session.execute(
        update(Job)
        .where(Job.id.in_(list(job_ids)), Job.state == "running", Job.worker == worker)
        .values(lease_expires_at=utcnow() + dt.timedelta(seconds=lease_s))
        .execution_options(synchronize_session=False)
    )
    return int(result.rowcount)  # type: ignore[attr-defined]


def complete_many(
    session: Session, job_ids: Sequence[int], worker: str, started_at: dt.datetime | None
) -> set[int]:
    """Mark jobs claimed together done; returns the ids still ours (the others' leases passed
    to another worker, whose results stand)."""
    now = utcnow()
    duration = (now - started_at).total_seconds() if started_at else None
    rows = session.execute(
        update(Job)
        .where(Job.id.in_(list(job_ids)), Job.state == "running", Job.worker == worker)
        .values(
            state="done",
            last_error=None,
            finished_at=now,
            duration_s=duration,
            lease_expires_at=None,
        )
        .returning(Job.id)
        .execution_options(synchronize_session=False)
    ).all()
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
        if claimed.episode_id:
            session.execute(
                update(Episode).where(Episode.id == claimed.episode_id).values(status="queued")
            )
            generation.bump(session, [claimed.episode_id])
        return "retry"
    if not _finish(
        session, claimed.id, worker, claimed.started_at, state="failed", last_error=error
    ):
        return "lost"
    if claimed.episode_id:
        session.execute(
            update(Episode)
            .where(Episode.id == claimed.episode_id)
            .values(status="failed", error=error)
        )
        generation.bump(session, [claimed.episode_id])
    return "failed"


def reap(session: Session) -> int:
    """Fail jobs whose lease expired with no attempts left; returns how many."""
    now = utcnow()
    dead = session.execute(
        select(Job.id, Job.episode_id, Job.attempts).where(
            Job.state == "running", Job.lease_expires_at < now, Job.attempts >= Job.max_attempts
        )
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
            session.execute(
                update(Episode).where(Episode.id == episode_id).values(status="failed", error=error)
            )
            generation.bump(session, [episode_id])
    return len(dead)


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
    return len(result.all())

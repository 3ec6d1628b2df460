"""Curation queries: reviews (append a verdict, an episode's history, a dataset's current
verdicts), the quality ranking and its `worst_fraction` flags, and spot-check rows."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import Episode, EpisodeFlag, EpisodeMetric, Review, SpotCheck
from service.db.rows import fetch_tuples
from service.errors import NotFound
from service.events.repository import emit

VERDICTS = ("keep", "drop")


def add(session: Session, episode: Episode, verdict: str, note: str, reviewer: str) -> Review:
    rows = add_many(session, [episode], verdict, note, reviewer)
    if not rows:
        raise NotFound(f"no episode {episode.id!r} (deleted while this review waited)")
    return rows[0]


def add_many(
    session: Session, episodes: Sequence[Episode], verdict: str, note: str, reviewer: str
) -> list[Review]:
    """One verdict for each of `episodes` that still exists; returns the rows added."""
    # The counter row first, then the rows that name an episode (the lock order of
    # service/db/generation.py): inserting a review takes a share lock on its episode, and
    # one taken before the counter deadlocks with a deletion that holds the counter.
    generation.bump(session, [e.id for e in episodes])
    # Stamped above, so locked: a deletion either committed before (the episode is gone
    # now) or waits for this transaction.
    ids = [e.id for e in episodes]
    present = set(session.scalars(select(Episode.id).where(Episode.id.in_(ids))))
    rows = []
    for episode in episodes:
        if episode.id not in present:
            continue
        previous = session.scalar(
            select(Review.verdict)
            .where(Review.episode_id == episode.id)
            .order_by(Review.id.desc())
            .limit(1)
        )
        row = Review(
            episode_id=episode.id,
            dataset=episode.dataset,
            verdict=verdict,
            previous=previous,
            note=note,
            reviewer=reviewer,
        )
        session.add(row)
        rows.append(row)
        emit(session, "reviewed", episode.id, episode.dataset, verdict=verdict, previous=previous)
    session.flush()
    return rows


def history(session: Session, episode_id: str) -> list[Review]:
    return list(
        session.scalars(select(Review).where(Review.episode_id == episode_id).order_by(Review.id))
    )


def current_verdicts(session: Session, dataset: str) -> dict[str, str]:
    """Latest verdict per reviewed episode of the dataset."""
    rows = fetch_tuples(
        session,
        select(Review.episode_id, Review.verdict)
        .where(Review.dataset == dataset)
        .order_by(Review.id),
    )
    return {eid: verdict for eid, verdict in rows}


WORST = "worst_fraction"


def ranked(session: Session, dataset: str, fraction: float) -> list[tuple[str, float]]:
    """The dataset's lowest-quality share, worst first: (episode id, quality)."""
    rows = session.execute(
        select(EpisodeMetric.episode_id, EpisodeMetric.value)
        .where(EpisodeMetric.dataset == dataset, EpisodeMetric.name == "quality")
        .where(EpisodeMetric.value.is_not(None))
        .order_by(EpisodeMetric.value, EpisodeMetric.episode_id)
    ).all()
    k = max(1, round(len(rows) * fraction)) if rows else 0
    return [(eid, float(v or 0.0)) for eid, v in rows[:k]]


def replace_worst(
    session: Session, dataset: str, ranked: Sequence[tuple[str, float]], fraction: float
) -> None:
    """Flag `ranked` `worst_fraction`, replacing the dataset's earlier such flags."""
    in_dataset = select(Episode.id).where(Episode.dataset == dataset)
    before = session.scalars(
        select(EpisodeFlag.episode_id).where(
            EpisodeFlag.reason == WORST, EpisodeFlag.episode_id.in_(in_dataset)
        )
    ).all()
    # Before the flags' rows, which take share locks on their episodes (the lock order of
    # service/db/generation.py).
    generation.bump(session, {*before, *(eid for eid, _ in ranked)})
    session.execute(
        delete(EpisodeFlag).where(
            EpisodeFlag.reason == WORST, EpisodeFlag.episode_id.in_(in_dataset)
        )
    )
    # An episode deleted since the ranking has no row to flag (the stamp above locked the
    # others: a deletion now waits for this transaction).
    ids = [eid for eid, _ in ranked]
    present = set(session.scalars(select(Episode.id).where(Episode.id.in_(ids))))
    for eid, q in ranked:
        if eid not in present:
            continue
        session.add(
            EpisodeFlag(
                episode_id=eid,
                reason=WORST,
                value=q,
                threshold=ranked[-1][1],
                detail=f"in the worst {fraction:.0%} of {dataset} by quality",
                scorer="curation",
                scorer_version="1",
            )
        )


def scored_ids(session: Session, dataset: str) -> list[str]:
    return list(
        session.scalars(
            select(Episode.id)
            .where(Episode.dataset == dataset, Episode.status == "scored")
            .order_by(Episode.id)
        )
    )


def add_spot_check(
    session: Session, dataset: str, fraction: float, seed: int, ids: list[str], by: str
) -> SpotCheck:
    row = SpotCheck(dataset=dataset, fraction=fraction, seed=seed, episode_ids=ids, created_by=by)
    session.add(row)
    session.flush()
    return row


def spot_checks(session: Session, dataset: str) -> list[SpotCheck]:
    return list(
        session.scalars(
            select(SpotCheck).where(SpotCheck.dataset == dataset).order_by(SpotCheck.id.desc())
        )
    )


def spot_check(session: Session, check_id: int) -> SpotCheck | None:
    return session.get(SpotCheck, check_id)

"""Review rows: append a verdict, read an episode's history, the current verdicts of a dataset."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import Episode, Review
from service.db.rows import fetch_tuples
from service.events.repository import emit

VERDICTS = ("keep", "drop")


def add(session: Session, episode: Episode, verdict: str, note: str, reviewer: str) -> Review:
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
    session.flush()
    generation.bump(session, [episode.id])  # a verdict changes what mixes may draw
    emit(session, "reviewed", episode.id, episode.dataset, verdict=verdict, previous=previous)
    return row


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

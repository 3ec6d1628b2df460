"""Dataset-level statistics read from the database: relative-rule baselines and report inputs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sqlalchemy import ColumnElement, and_, case, exists, false, func, or_, select
from sqlalchemy.orm import Session

from service.datasets.report import ReportInput
from service.datasets.repository import get_config, policy_of
from service.db.models import Episode, EpisodeFlag, EpisodeMetric, EpisodeVector
from service.scoring.relative import RELATIVE_REASONS, Baseline, Moments, baseline


def dataset_names(session: Session) -> list[str]:
    return list(session.scalars(select(Episode.dataset).distinct().order_by(Episode.dataset)))


def _moments(session: Session, dataset: str, metric: str) -> Moments:
    v = EpisodeMetric.value
    count, total, total_sq = session.execute(
        select(func.count(v), func.sum(v), func.sum(v * v))
        .join(Episode, Episode.id == EpisodeMetric.episode_id)
        .where(Episode.dataset == dataset, Episode.status == "scored", EpisodeMetric.name == metric)
        .where(v.is_not(None))
    ).one()
    return Moments.of(int(count or 0), float(total or 0.0), float(total_sq or 0.0))


def metric_values(session: Session, dataset: str, metric: str) -> np.ndarray:
    rows = session.execute(
        select(EpisodeMetric.value)
        .join(Episode, Episode.id == EpisodeMetric.episode_id)
        .where(Episode.dataset == dataset, Episode.status == "scored", EpisodeMetric.name == metric)
        .where(EpisodeMetric.value.is_not(None))
    ).scalars()
    return np.fromiter(rows, dtype=np.float64)


def baselines(session: Session, datasets: Sequence[str] | None = None) -> dict[str, Baseline]:
    names = list(datasets) if datasets else dataset_names(session)
    out: dict[str, Baseline] = {}
    for name in names:
        rule = policy_of(get_config(session, name)).outlier_rule
        lengths = metric_values(session, name, "length") if rule == "mad" else None
        out[name] = baseline(
            name, rule, _moments(session, name, "length"), _moments(session, name, "jerk"), lengths
        )
    return out


def _metric_outside(name: str, lo: float | None, hi: float | None) -> ColumnElement[bool]:
    m = EpisodeMetric
    bounds = []
    if lo is not None:
        bounds.append(m.value < lo)
    if hi is not None:
        bounds.append(m.value > hi)
    if not bounds:
        return false()
    return exists().where(m.episode_id == Episode.id, m.name == name, or_(*bounds))


def flag_condition(reasons: Sequence[str], bases: dict[str, Baseline]) -> ColumnElement[bool]:
    """SQL that is true for episodes carrying any of `reasons` (all reasons when empty)."""
    stored = [r for r in reasons if r not in RELATIVE_REASONS]
    relative = [r for r in reasons if r in RELATIVE_REASONS] if reasons else list(RELATIVE_REASONS)
    parts: list[ColumnElement[bool]] = []
    if stored or not reasons:
        cond = EpisodeFlag.episode_id == Episode.id
        if stored:
            cond = and_(cond, EpisodeFlag.reason.in_(stored))
        parts.append(exists().where(cond))
    for b in bases.values():
        per: list[ColumnElement[bool]] = []
        if "length_outlier" in relative and b.length_lo is not None:
            per.append(_metric_outside("length", b.length_lo, b.length_hi))
        if "jerk_outlier" in relative and b.jerk_hi is not None:
            per.append(_metric_outside("jerk", None, b.jerk_hi))
        if per:
            parts.append(and_(Episode.dataset == b.dataset, Episode.status == "scored", or_(*per)))
    return or_(*parts) if parts else false()


# --- report inputs ---------------------------------------------------------------------------

SAMPLE_EPISODES = 2000


def _scored_ids(session: Session, dataset: str, unflagged: bool) -> list[str]:
    q = select(Episode.id).where(Episode.dataset == dataset, Episode.status == "scored")
    if unflagged:
        q = q.where(~flag_condition([], baselines(session, [dataset])))
    return list(session.scalars(q.order_by(Episode.id)))


def vectors(
    session: Session,
    dataset: str,
    name: str,
    *,
    unflagged: bool = False,
    sample: int | None = None,
    seed: int = 0,
) -> tuple[list[np.ndarray], int]:
    """Per-episode float vectors of one name, optionally a seeded uniform sample of episodes.

    Returns (vectors, population): the population is how many episodes were eligible.
    """
    ids: list[str] | None = None
    if unflagged or sample is not None:
        ids = _scored_ids(session, dataset, unflagged)
        population = len(ids)
        if sample is not None and len(ids) > sample:
            pick = np.random.default_rng(seed).choice(len(ids), sample, replace=False)
            ids = [ids[i] for i in np.sort(pick)]
    q = (
        select(EpisodeVector.data)
        .join(Episode, Episode.id == EpisodeVector.episode_id)
        .where(Episode.dataset == dataset, Episode.status == "scored", EpisodeVector.name == name)
    )
    blobs: list[bytes] = []
    if ids is None:
        blobs = list(session.scalars(q))
        population = len(blobs)
    else:
        for i in range(0, len(ids), 500):
            blobs += session.scalars(q.where(EpisodeVector.episode_id.in_(ids[i : i + 500])))
    return [np.frombuffer(b, dtype="<f8") for b in blobs], population


def stack_same_width(rows: list[np.ndarray]) -> np.ndarray:
    """Stack vectors of the most common width (episodes of another width are left out)."""
    if not rows:
        return np.empty((0, 0))
    widths = np.array([r.size for r in rows])
    common = int(np.bincount(widths).argmax())
    if np.all(widths == common):
        return np.frombuffer(b"".join(r.tobytes() for r in rows), dtype="<f8").reshape(-1, common)
    return np.stack([r for r in rows if r.size == common])


def count_flagged(session: Session, dataset: str) -> int:
    cond = flag_condition([], baselines(session, [dataset]))
    return int(
        session.scalar(
            select(func.count()).select_from(Episode).where(Episode.dataset == dataset, cond)
        )
        or 0
    )


def report_input(session: Session, dataset: str) -> ReportInput:
    counts = {
        k: int(n)
        for k, n in session.execute(
            select(Episode.status, func.count())
            .where(Episode.dataset == dataset)
            .group_by(Episode.status)
        )
    }
    known, true = session.execute(
        select(
            func.count(Episode.success),
            func.coalesce(func.sum(case((Episode.success.is_(True), 1), else_=0)), 0),
        ).where(Episode.dataset == dataset)
    ).one()
    policy = policy_of(get_config(session, dataset))
    fps, population = vectors(session, dataset, "fingerprint", sample=SAMPLE_EPISODES)
    stats, _ = vectors(session, dataset, "action_stats")
    return ReportInput(
        dataset=dataset,
        episodes=sum(counts.values()),
        scored=counts.get("scored", 0),
        failed=counts.get("failed", 0),
        success_true=int(true or 0),
        success_known=int(known or 0),
        lengths=metric_values(session, dataset, "length"),
        jerks=metric_values(session, dataset, "jerk"),
        action_stats=stack_same_width(stats),
        fingerprints=stack_same_width(fps),
        fingerprint_population=population,
        action_low=policy.action_low,
        action_high=policy.action_high,
        flagged=count_flagged(session, dataset),
    )

"""Dataset-level statistics read from the database: relative-rule baselines and report inputs."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sqlalchemy import ColumnElement, and_, case, exists, false, func, or_, select
from sqlalchemy.orm import Session

from service.datasets.report import ReportInput
from service.datasets.repository import get_config, policy_of
from service.db.models import Episode, EpisodeFlag, EpisodeMetric, EpisodeVector
from service.db.rows import fetch_tuples
from service.scoring.relative import (
    RELATIVE_REASONS,
    Baseline,
    Moments,
    baseline,
    baseline_of_arrays,
)


def dataset_names(session: Session) -> list[str]:
    return list(session.scalars(select(Episode.dataset).distinct().order_by(Episode.dataset)))


def _moments(session: Session, dataset: str, metric: str) -> Moments:
    v = EpisodeMetric.value
    count, total, total_sq = session.execute(
        select(func.count(v), func.sum(v), func.sum(v * v))
        .where(EpisodeMetric.dataset == dataset, EpisodeMetric.name == metric)
        .where(v.is_not(None))
    ).one()
    return Moments.of(int(count or 0), float(total or 0.0), float(total_sq or 0.0))


def baselines(session: Session, datasets: Sequence[str] | None = None) -> dict[str, Baseline]:
    names = list(datasets) if datasets else dataset_names(session)
    out: dict[str, Baseline] = {}
    for name in names:
        rule = policy_of(get_config(session, name)).outlier_rule
        lengths = _values(session, name, "length") if rule == "mad" else None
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
# Clustering is O(n²) in time and memory; 1,000 fingerprints keep it well under a second.
DIVERSITY_SAMPLE = 1000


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
    if unflagged:
        ids = _scored_ids(session, dataset, unflagged)
    elif sample is not None:
        ids = [
            r[0]
            for r in fetch_tuples(
                session,
                select(EpisodeVector.episode_id)
                .where(EpisodeVector.dataset == dataset, EpisodeVector.name == name)
                .order_by(EpisodeVector.episode_id),
            )
        ]
    if ids is not None:
        population = len(ids)
        if sample is not None and len(ids) > sample:
            pick = np.random.default_rng(seed).choice(len(ids), sample, replace=False)
            ids = [ids[i] for i in np.sort(pick)]
    # Episodes keep their latest scoring's vectors while re-scored; failed ones keep none.
    q = select(EpisodeVector.data).where(
        EpisodeVector.dataset == dataset, EpisodeVector.name == name
    )
    blobs: list[bytes] = []
    if ids is None:
        blobs = [row[0] for row in fetch_tuples(session, q)]
        population = len(blobs)
    else:
        for i in range(0, len(ids), 500):
            part = q.where(EpisodeVector.episode_id.in_(ids[i : i + 500]))
            blobs += [row[0] for row in fetch_tuples(session, part)]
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
    fps, population = vectors(session, dataset, "fingerprint", sample=DIVERSITY_SAMPLE)
    stats, _ = vectors(session, dataset, "action_stats")
    lengths = _values(session, dataset, "length")
    jerks = _values(session, dataset, "jerk")
    # Flagged = stored flags ∪ relative outliers, judged in numpy on the arrays just read
    # rather than by a second pass of correlated SQL.
    base = baseline_of_arrays(dataset, policy.outlier_rule, lengths, jerks)
    by_reason = flagged_by_reason(session, dataset, base)
    flagged_ids = set().union(*by_reason.values()) if by_reason else set()
    return ReportInput(
        dataset=dataset,
        episodes=sum(counts.values()),
        scored=counts.get("scored", 0),
        failed=counts.get("failed", 0),
        success_true=int(true or 0),
        success_known=int(known or 0),
        lengths=lengths,
        jerks=jerks,
        action_stats=stack_same_width(stats),
        fingerprints=stack_same_width(fps),
        fingerprint_population=population,
        action_low=policy.action_low,
        action_high=policy.action_high,
        flagged=len(flagged_ids),
    )


def flagged_by_reason(
    session: Session, dataset: str, base: Baseline | None = None
) -> dict[str, set[str]]:
    """Episode ids per flag reason, stored and relative, for one dataset as it is now."""
    if base is None:
        base = baselines(session, [dataset])[dataset]
    out: dict[str, set[str]] = {}
    for eid, reason in session.execute(
        select(EpisodeFlag.episode_id, EpisodeFlag.reason)
        .join(Episode, Episode.id == EpisodeFlag.episode_id)
        .where(Episode.dataset == dataset)
    ):
        out.setdefault(reason, set()).add(eid)
    length = _ids_outside(session, dataset, "length", base.length_lo, base.length_hi)
    jerk = _ids_outside(session, dataset, "jerk", None, base.jerk_hi)
    if length:
        out["length_outlier"] = length
    if jerk:
        out["jerk_outlier"] = jerk
    return out


def _values(session: Session, dataset: str, metric: str) -> np.ndarray:
    """One metric over the dataset, from one covering-index scan."""
    rows = fetch_tuples(
        session,
        select(EpisodeMetric.value).where(
            EpisodeMetric.dataset == dataset,
            EpisodeMetric.name == metric,
            EpisodeMetric.value.is_not(None),
        ),
    )
    return np.fromiter((r[0] for r in rows), dtype=np.float64, count=len(rows))


def _ids_outside(
    session: Session, dataset: str, metric: str, lo: float | None, hi: float | None
) -> set[str]:
    """Episodes whose metric lies outside [lo, hi]: two short index ranges."""
    bounds = []
    if lo is not None:
        bounds.append(EpisodeMetric.value < lo)
    if hi is not None:
        bounds.append(EpisodeMetric.value > hi)
    if not bounds:
        return set()
    rows = fetch_tuples(
        session,
        select(EpisodeMetric.episode_id).where(
            EpisodeMetric.dataset == dataset, EpisodeMetric.name == metric, or_(*bounds)
        ),
    )
    return {r[0] for r in rows}

"""Which episodes a mix may use, read from the database.

The rule (`decide`): a curator's verdict wins when there is one (keep / drop); otherwise an
episode is eligible when it is scored and carries no flag that the request does not tolerate —
stored flags and relative ones judged against the dataset now. Verdicts come from curators'
reviews (service/curation); a review bumps the eligibility generation like any other change.
"""

from __future__ import annotations

import datetime as dt
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.datasets.repository import get_config, policy_of
from service.datasets.statistics import DIVERSITY_SAMPLE, baselines, vectors
from service.db.models import Episode, EpisodeFlag, EpisodeMetric
from service.db.rows import fetch_tuples
from service.mixing.manifest import Pool
from service.scoring.core import kept_failure
from service.scoring.relative import Baseline


@dataclass(frozen=True)
class Filters:
    datasets: Sequence[str] = ()
    embodiments: Sequence[str] = ()
    tasks: Sequence[str] = ()
    created_after: dt.datetime | None = None
    created_before: dt.datetime | None = None
    tolerate: frozenset[str] = frozenset()  # flag reasons that do not exclude
    exclude_only: frozenset[str] | None = None  # when set, only these reasons exclude
    keep_failed_fraction: float | None = None  # overrides the dataset policy's
    quality: bool = False  # compute success rate and diversity per dataset
    trim: bool = False


def verdicts(session: Session, dataset: str) -> dict[str, str]:
    """Curators' current verdicts ("keep" / "drop") by episode."""
    from service.curation.repository import current_verdicts

    return current_verdicts(session, dataset)


def decide(reasons: set[str], verdict: str | None, f: Filters) -> str | None:
    """None when eligible, else the reason it is excluded."""
    if verdict == "keep":
        return None
    if verdict == "drop":
        return "curator_drop"
    blocking = reasons - f.tolerate
    if f.exclude_only is not None:
        blocking &= f.exclude_only
    return min(blocking) if blocking else None


def pools(session: Session, f: Filters) -> list[Pool]:
    q = select(Episode.id, Episode.dataset, Episode.task, Episode.sha256, Episode.status).order_by(
        Episode.dataset, Episode.id
    )
    if f.datasets:
        q = q.where(Episode.dataset.in_(f.datasets))
    if f.embodiments:
        q = q.where(Episode.embodiment.in_(f.embodiments))
    if f.tasks:
        q = q.where(Episode.task.in_(f.tasks))
    if f.created_after is not None:
        q = q.where(Episode.created_at >= f.created_after.astimezone(dt.UTC).replace(tzinfo=None))
    if f.created_before is not None:
        q = q.where(Episode.created_at < f.created_before.astimezone(dt.UTC).replace(tzinfo=None))
    rows = fetch_tuples(session, q)
    names = sorted({r[1] for r in rows} | set(f.datasets))
    flags: dict[str, set[str]] = {}
    for eid, reason in session.execute(
        select(EpisodeFlag.episode_id, EpisodeFlag.reason)
        .join(Episode, Episode.id == EpisodeFlag.episode_id)
        .where(Episode.dataset.in_(names))
    ):
        flags.setdefault(eid, set()).add(reason)
    bases = baselines(session, names)
    out: dict[str, Pool] = {n: Pool(n, [], [], [], []) for n in names}
    by_dataset: dict[str, list[tuple[str, str, str, str]]] = {}
    for eid, dataset, task, sha, status in rows:
        by_dataset.setdefault(dataset, []).append((eid, task, sha, status))
    for name in names:
        _fill(session, out[name], by_dataset.get(name, []), flags, bases[name], f)
        if f.quality:
            _quality(session, out[name])
    return [out[n] for n in names]


def _fill(
    session: Session,
    pool: Pool,
    items: list[tuple[str, str, str, str]],
    flags: dict[str, set[str]],
    base: Baseline,
    f: Filters,
) -> None:
    """Sort one dataset's episodes into eligible and excluded-by-reason.

    Only episodes with a reason or a verdict are judged one by one; the rest — most of a
    healthy dataset — are taken in bulk.
    """
    length_ids, lengths = _metric_arrays(session, pool.dataset, "length")
    jerk_ids, jerks = _metric_arrays(session, pool.dataset, "jerk")
    keep_failed = (
        f.keep_failed_fraction
        if f.keep_failed_fraction is not None
        else policy_of(get_config(session, pool.dataset)).keep_failed_fraction
    )
    scored = [i for i in items if i[3] == "scored"]
    for _eid, _task, _sha, status in items:
        if status != "scored":
            key = f"not_scored:{status}"
            pool.excluded[key] = pool.excluded.get(key, 0) + 1
    reasons: dict[str, set[str]] = {}
    for eid, _task, _sha, _status in scored:
        if eid in flags:
            reasons[eid] = set(flags[eid])
    for eid in length_ids[base.length_mask(lengths)].tolist():
        reasons.setdefault(eid, set()).add("length_outlier")
    for eid in jerk_ids[base.jerk_mask(jerks)].tolist():
        reasons.setdefault(eid, set()).add("jerk_outlier")
    verdict_of = verdicts(session, pool.dataset)
    excluded: set[str] = set()
    for eid in set(reasons) | set(verdict_of):
        why_set = reasons.get(eid, set())
        if "failed_episode" in why_set and kept_failure(eid, keep_failed):
            why_set.discard("failed_episode")
        why = decide(why_set, verdict_of.get(eid), f)
        if why is not None:
            excluded.add(eid)
            pool.excluded[why] = pool.excluded.get(why, 0) + 1
    chosen = [i for i in scored if i[0] not in excluded] if excluded else scored
    pool.ids = [i[0] for i in chosen]
    pool.tasks = [i[1] for i in chosen]
    pool.sha256 = [i[2] for i in chosen]
    length_of = dict(zip(length_ids.tolist(), lengths.tolist(), strict=True))
    pool.steps = [length_of.get(eid, 0.0) for eid in pool.ids]
    if f.trim:
        metric = _metrics(session, pool.dataset, ("keep_start", "keep_end"))
        pool.keep = []
        for eid in pool.ids:
            m = metric.get(eid, {})
            ks, ke = m.get("keep_start"), m.get("keep_end")
            pool.keep.append((ks, ke) if ks is not None and ke is not None else None)


def _metric_arrays(session: Session, dataset: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    rows = fetch_tuples(
        session,
        select(EpisodeMetric.episode_id, EpisodeMetric.value).where(
            EpisodeMetric.dataset == dataset,
            EpisodeMetric.name == name,
            EpisodeMetric.value.is_not(None),
        ),
    )
    ids = np.array([r[0] for r in rows], dtype=object)
    return ids, np.fromiter((r[1] for r in rows), dtype=np.float64, count=len(rows))


def _metrics(session: Session, dataset: str, names: Sequence[str]) -> dict[str, dict[str, float]]:
    rows = fetch_tuples(
        session,
        select(EpisodeMetric.episode_id, EpisodeMetric.name, EpisodeMetric.value).where(
            EpisodeMetric.dataset == dataset, EpisodeMetric.name.in_(names)
        ),
    )
    out: dict[str, dict[str, float]] = {}
    for eid, name, value in rows:
        out.setdefault(eid, {})[name] = value
    return out


def _quality(session: Session, pool: Pool) -> None:
    """Success rate over known outcomes and mean fingerprint distance, of the eligible set."""
    if not pool.ids:
        return
    known = fetch_tuples(
        session,
        select(Episode.success).where(
            Episode.dataset == pool.dataset,
            Episode.status == "scored",
            Episode.success.is_not(None),
        ),
    )
    if known:
        pool.success_rate = float(np.mean([bool(k[0]) for k in known]))
    fps, _ = vectors(session, pool.dataset, "fingerprint", sample=DIVERSITY_SAMPLE)
    widths = {v.size for v in fps}
    if len(fps) >= 2 and len(widths) == 1:
        from scipy.spatial.distance import pdist

        d = pdist(np.stack(fps))
        pool.diversity = float(d.mean()) if d.size and np.isfinite(d).all() else math.nan

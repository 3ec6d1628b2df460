"""Dataset-level statistics read from the database: relative-rule baselines and report inputs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import ColumnElement, and_, case, exists, false, func, or_, select
from sqlalchemy.orm import Session

from service.datasets.report import ReportInput
from service.datasets.repository import get_config, mapping_of, policy_of
from service.db.idlists import in_ids
from service.db.models import Episode, EpisodeFlag, EpisodeMetric, EpisodeVector
from service.db.rows import fetch_tuples
from service.scoring import moments
from service.scoring.relative import (
    ABSOLUTE_REASONS,
    RELATIVE_REASONS,
    Judgement,
    judge,
)


def dataset_names(session: Session) -> list[str]:
    return list(session.scalars(select(Episode.dataset).distinct().order_by(Episode.dataset)))


@dataclass(frozen=True)
class Judged:
    """A dataset's relative judgement with the episode ids it is aligned to (sorted)."""

    ids: npt.NDArray[Any]  # S32
    scored: npt.NDArray[np.bool_]
    judgement: Judgement
    member: npt.NDArray[np.bool_]  # in the baseline: scored and no absolute flag
    jerks: npt.NDArray[np.float64]  # time-normalised, aligned with ids
    # Whether each episode has any stored flag, where the source knows without a query (the
    # mixing index); None: ask the database (`flag_condition`).
    stored_flags: npt.NDArray[np.bool_] | None = None

    def member_ids(self) -> list[str]:
        return [e.decode() for e in self.ids[self.member].tolist()]

    def at(self, episode_id: str) -> int | None:
        key = np.array([episode_id], dtype="S32")
        i = int(np.searchsorted(self.ids, key)[0])
        return i if i < self.ids.size and self.ids[i] == key[0] else None

    def unflagged_ids(self) -> list[str] | None:
        """Scored episodes with no flag, stored or relative (None: stored flags unknown)."""
        if self.stored_flags is None:
            return None
        g = self.judgement
        keep = self.scored & ~self.stored_flags & ~g.length_out & ~g.jerk_out & ~g.camera_out
        return [e.decode() for e in self.ids[keep].tolist()]

    def outliers(self, reason: str) -> list[str]:
        g = self.judgement
        mask = {"length_outlier": g.length_out, "camera_missing": g.camera_out}.get(
            reason, g.jerk_out
        )
        return [e.decode() for e in self.ids[mask & self.scored].tolist()]


def judged(session: Session, dataset: str) -> Judged:
    """Read what the relative rules need (one pass over the dataset's episodes, whose rows
    carry the metrics they judge since migrations 0022 and 0026, plus its absolute flags) and judge
    it."""
    rows = fetch_tuples(
        session,
        select(
            Episode.id,
            Episode.status,
            Episode.length,
            Episode.jerk,
            Episode.cameras,
            Episode.task,
            Episode.duration,
        )
        .where(Episode.dataset == dataset)
        .order_by(Episode.id),
    )
    ids = np.array([r[0] for r in rows], dtype="S32")
    scored = np.array([r[1] == "scored" for r in rows], dtype=bool)
    lengths = np.array([r[2] for r in rows], dtype=np.float64)
    jerks = np.array([r[3] for r in rows], dtype=np.float64)
    cameras = np.array([r[4] for r in rows], dtype=np.float64)
    durations = np.array([r[6] for r in rows], dtype=np.float64)
    # A code per task: the relative rules judge each task among its own episodes.
    _, tasks = np.unique(np.array([r[5] or "" for r in rows], dtype=object), return_inverse=True)
    absolute = fetch_tuples(
        session,
        select(EpisodeFlag.episode_id)
        .join(Episode, Episode.id == EpisodeFlag.episode_id)
        .where(Episode.dataset == dataset, EpisodeFlag.reason.in_(ABSOLUTE_REASONS)),
    )
    bad = np.zeros(ids.size, dtype=bool)
    if absolute and ids.size:
        want = np.array([r[0] for r in absolute], dtype="S32")
        pos = np.clip(np.searchsorted(ids, want), 0, ids.size - 1)
        bad[pos[ids[pos] == want]] = True
    policy = policy_of(get_config(session, dataset))
    member = scored & ~bad & np.isfinite(lengths)
    judgement = judge(
        dataset,
        policy.outlier_rule,
        lengths,
        jerks,
        member,
        cameras,
        tasks=tasks,
        durations=durations,
        jerk_ratio=policy.jerk_outlier_ratio,
    )
    return Judged(ids, scored, judgement, member, jerks)


def judgements(session: Session, datasets: Sequence[str] | None = None) -> dict[str, Judged]:
    """Each dataset (every one when None) read from the database and judged."""
    names = list(datasets) if datasets else dataset_names(session)
    return {name: judged(session, name) for name in names}


# Where a request's relative judgements come from: `judgements` above, or an API process's
# mixing index once it is loaded (service/mixing/eligibility.py `judge_with`), which holds
# them for every dataset without reading one per request.
Judge = Callable[[Session, Sequence[str] | None], dict[str, Judged]]


def flag_condition(reasons: Sequence[str], judged_: dict[str, Judged]) -> ColumnElement[bool]:
    """SQL that is true for episodes carrying any of `reasons` (all reasons when empty)."""
    stored = [r for r in reasons if r not in RELATIVE_REASONS]
    relative = [r for r in reasons if r in RELATIVE_REASONS] if reasons else list(RELATIVE_REASONS)
    parts: list[ColumnElement[bool]] = []
    if stored or not reasons:
        cond = EpisodeFlag.episode_id == Episode.id
        if stored:
            cond = and_(cond, EpisodeFlag.reason.in_(stored))
        parts.append(exists().where(cond))
    # Relative outliers are few by construction: judged in numpy, matched by id.
    ids = sorted({eid for j in judged_.values() for r in relative for eid in j.outliers(r)})
    if ids:
        parts.append(in_ids(Episode.id, ids))  # 10^4+ outliers in a 10^6 dataset
    return or_(*parts) if parts else false()


# --- report inputs ---------------------------------------------------------------------------

SAMPLE_EPISODES = 2000
# Clustering is O(n²) in time and memory; 1,000 fingerprints keep it well under a second.
DIVERSITY_SAMPLE = 1000


def _scored_ids(session: Session, dataset: str, unflagged: bool, judge: Judge) -> list[str]:
    q = select(Episode.id).where(Episode.dataset == dataset, Episode.status == "scored")
    if unflagged:
        judged_ = judge(session, [dataset])
        known = judged_[dataset].unflagged_ids()
        if known is not None:  # the index knows every stored flag: no query
            return known
        q = q.where(~flag_condition([], judged_))
    return list(session.scalars(q.order_by(Episode.id)))


def vectors(
    session: Session,
    dataset: str,
    name: str,
    *,
    unflagged: bool = False,
    sample: int | None = None,
    seed: int = 0,
    only: Sequence[str] | None = None,
    judge: Judge = judgements,
) -> tuple[list[np.ndarray], int]:
    """Per-episode float vectors of one name, optionally a seeded uniform sample of episodes
    (of the scored unflagged ones, or of the ids in `only`).

    Returns (vectors, population): the population is how many episodes were eligible.
    """
    ids: list[str] | None = None
    if only is not None:
        ids = list(only)
    elif unflagged:
        ids = _scored_ids(session, dataset, unflagged, judge)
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
    elif ids:
        # One statement however many ids (the report passes its whole baseline): 500-id
        # chunks cost 1,200 statements, mostly compiling them, for 3 × 10^5 episodes.
        blobs = [
            row[0] for row in fetch_tuples(session, q.where(in_ids(EpisodeVector.episode_id, ids)))
        ]
    return [np.frombuffer(b, dtype="<f8") for b in blobs], population


def stack_samples(rows: list[np.ndarray], dims: int) -> np.ndarray:
    """Episodes' `action_sample` vectors (rows × dims, flattened) as one (rows, dims) array;
    a vector of another width (another robot's actions) is left out."""
    if dims == 0:
        return np.empty((0, 0))
    parts = [r.reshape(-1, dims) for r in rows if r.size % dims == 0]
    return np.concatenate(parts) if parts else np.empty((0, dims))


def stack_same_width(rows: list[np.ndarray]) -> np.ndarray:
    """Stack vectors of the most common width (episodes of another width are left out)."""
    if not rows:
        return np.empty((0, 0))
    widths = np.array([r.size for r in rows])
    common = int(np.bincount(widths).argmax())
    if np.all(widths == common):
        return np.frombuffer(b"".join(r.tobytes() for r in rows), dtype="<f8").reshape(-1, common)
    return np.stack([r for r in rows if r.size == common])


def moments_rows(
    session: Session,
    dataset: str,
    *,
    unflagged: bool = False,
    sample: int | None = None,
    only: Sequence[str] | None = None,
    judge: Judge = judgements,
) -> np.ndarray:
    """Per-episode action moments as one (k, 5d) array (service/scoring/moments.py), read
    from `action_moments` and, for episodes not re-scored since, the legacy `action_stats`."""
    kw: dict[str, Any] = {"unflagged": unflagged, "sample": sample, "only": only, "judge": judge}
    rows, _ = vectors(session, dataset, moments.NAME, **kw)
    legacy, _ = vectors(session, dataset, moments.LEGACY_NAME, **kw)
    return moments.stacked(rows, legacy)


def report_input(session: Session, dataset: str, judge: Judge = judgements) -> ReportInput:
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
    lengths = _values(session, dataset, "length")
    j = judge(session, [dataset])[dataset]
    # Action and jerk statistics over the baseline (episodes that pass the absolute rules):
    # one float32-max buffer must not become the dataset's mean.
    baseline_ids = j.member_ids()
    jerks = _values(session, dataset, "jerk", only=set(baseline_ids))
    by_reason = flagged_by_reason(session, dataset, j)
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
        moments=moments_rows(session, dataset, only=baseline_ids),
        jerks_per_s3=j.jerks[j.member & np.isfinite(j.jerks)],
        fingerprints=stack_same_width(fps),
        fingerprint_population=population,
        action_low=policy.action_low,
        action_high=policy.action_high,
        flagged=len(flagged_ids),
        jerk_outliers=len(by_reason.get("jerk_outlier", ())),
        length_outliers=len(by_reason.get("length_outlier", ())),
        length_basis=j.judgement.length_basis(),
        small_task_episodes=int(j.judgement.unjudged.sum()),
        baseline=j.judgement.members,
        dim_names=dimension_names(session, dataset).get("action", []),
    )


def flagged_by_reason(
    session: Session, dataset: str, j: Judged | None = None
) -> dict[str, set[str]]:
    """Scored episode ids per flag reason, stored and relative, for one dataset as it is now."""
    if j is None:
        j = judged(session, dataset)
    out: dict[str, set[str]] = {}
    for eid, reason in session.execute(
        select(EpisodeFlag.episode_id, EpisodeFlag.reason)
        .join(Episode, Episode.id == EpisodeFlag.episode_id)
        .where(Episode.dataset == dataset, Episode.status == "scored")
    ):
        out.setdefault(reason, set()).add(eid)
    for reason in RELATIVE_REASONS:
        ids = j.outliers(reason)
        if ids:
            out[reason] = set(ids)
    return out


def flag_counts(session: Session, judged_: dict[str, Judged]) -> dict[str, dict[str, int]]:
    """Scored episodes per flag reason, stored and relative, for each judged dataset: one
    grouped count over the flags, not their ids (`flagged_by_reason` dataset by dataset)."""
    out: dict[str, dict[str, int]] = {name: {} for name in judged_}
    for dataset, reason, n in session.execute(
        select(Episode.dataset, EpisodeFlag.reason, func.count())
        .join(Episode, Episode.id == EpisodeFlag.episode_id)
        .where(Episode.status == "scored")
        .group_by(Episode.dataset, EpisodeFlag.reason)
    ):
        if dataset in out:
            out[dataset][reason] = int(n)
    for name, j in judged_.items():
        for reason in RELATIVE_REASONS:
            k = len(j.outliers(reason))
            if k:
                out[name][reason] = k
    return {name: dict(sorted(counts.items())) for name, counts in out.items()}


def dimension_names(session: Session, dataset: str) -> dict[str, list[str]]:
    """Per role, the dataset's dimension order (winnow_client.layout): the one its config
    holds, or, for a role none is pinned for (a dataset scored before orders were pinned),
    the names of its most recently scored episode."""
    mapping = mapping_of(get_config(session, dataset))
    pinned = {role: list(m.names) for role, m in mapping.items() if m.names}
    if len(pinned) == 2:
        return pinned
    return {**_latest_names(session, dataset), **pinned}


def _latest_names(session: Session, dataset: str) -> dict[str, list[str]]:
    """Per role, the dimension names of the dataset's most recently scored episode (none when
    it predates recorded decodings). One step down the (dataset, scored_at) index: a filter
    on `decoding` would scan every older row of a dataset scored before names were kept."""
    decoding = session.scalar(
        select(Episode.decoding)
        .where(Episode.dataset == dataset, Episode.status == "scored")
        .order_by(Episode.scored_at.desc(), Episode.id.desc())
        .limit(1)
    )
    if not isinstance(decoding, dict):
        return {}
    return {
        role: [str(n) for n in info.get("names") or []]
        for role, info in decoding.items()
        if isinstance(info, dict)
    }


def _values(
    session: Session, dataset: str, metric: str, only: set[str] | None = None
) -> np.ndarray:
    """One metric over the dataset (or the episodes in `only`), from one covering-index scan."""
    rows = fetch_tuples(
        session,
        select(EpisodeMetric.value, EpisodeMetric.episode_id).where(
            EpisodeMetric.dataset == dataset,
            EpisodeMetric.name == metric,
            EpisodeMetric.value.is_not(None),
        ),
    )
    if only is not None:
        rows = [r for r in rows if r[1] in only]
    return np.fromiter((r[0] for r in rows), dtype=np.float64, count=len(rows))

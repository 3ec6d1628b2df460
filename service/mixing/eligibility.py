"""Which episodes a mix may use: vectorised over the eligibility index (service/mixing/index.py).

The rule: a curator's verdict wins when there is one (keep / drop); otherwise an episode is
eligible when it is scored and carries no flag that the request does not tolerate — stored flags
and relative ones (length and jerk outliers) judged against the dataset now. An excluded episode
is counted under the first of its blocking reasons by name, or `curator_drop`, or
`not_scored:<status>`.

Each dataset's pool is computed once per (segment version, filters, policy) and kept with the
segment, so a mix after an upload to one dataset recomputes that dataset only.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from service.datasets.report import diversity as diversity_of
from service.datasets.statistics import (
    DIVERSITY_SAMPLE,
    Judge,
    Judged,
    judged,
    stack_same_width,
    vectors,
)
from service.datasets.statistics import judgements as read_judgements
from service.db.models import Episode, EpisodeMetric
from service.db.rows import fetch_tuples
from service.mixing.columns import FAILED, VERDICTS
from service.mixing.groups import BY_DATASET
from service.mixing.index import EligibilityIndex, Segment, Snapshot
from service.mixing.manifest import Pool
from service.mixing.memo import memo
from service.mixing.reads import micros_of
from service.scoring.policy import Policy
from service.scoring.relative import ABSOLUTE_REASONS, Judgement, judge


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
    group_by: str = "dataset"  # attach each episode's group (service/mixing/groups.py)


def pools(session: Session, snap: Snapshot, f: Filters) -> list[Pool]:
    """One pool per dataset, sorted by name: every dataset asked for, else every dataset with
    an episode that passes the attribute filters."""
    names = sorted(set(f.datasets)) if f.datasets else sorted(snap.segments)
    per_dataset = dataclasses.replace(f, datasets=(), quality=False, group_by=BY_DATASET)
    out: list[Pool] = []
    for name in names:
        seg = snap.segments.get(name)
        if seg is None:
            out.append(_empty(name, snap))
            continue
        policy = snap.policy(name)
        pool = memo(
            seg,
            # The policy's parts a pool depends on (a Policy with bounds lists is unhashable).
            ("pool", per_dataset, *_judged_by(policy), policy.keep_failed_fraction),
            lambda seg=seg: _pool(session, snap, seg, per_dataset),  # type: ignore[misc]
        )
        if pool is None:
            if f.datasets:
                out.append(_empty(name, snap))
            continue
        if f.group_by not in (BY_DATASET, "task") and len(pool):
            pool = memo(
                seg,
                ("grouped", per_dataset, *_judged_by(policy), policy.keep_failed_fraction,
                 f.group_by),
                lambda seg=seg, pool=pool: _grouped(session, snap, seg, pool, f.group_by),  # type: ignore[misc]
            )  # fmt: skip
        if f.quality:
            rate, diversity = memo(
                seg,
                ("quality",),
                lambda seg=seg: _quality(session, seg, snap),  # type: ignore[misc]
            )
            pool = dataclasses.replace(pool, success_rate=rate, diversity=diversity)
        out.append(pool)
    return out


COLUMN_OF = {"embodiment": "embodiment", "robot_id": "robot", "operator": "operator"}


def _grouped(session: Session, snap: Snapshot, seg: Segment, pool: Pool, group_by: str) -> Pool:
    """The pool with each episode's group: a label the index holds, or a metadata key read
    from the episodes' `extra` once per segment version (missing: the group "")."""
    rows = np.searchsorted(seg.cols["id"], pool.ids)  # both sorted by id; pool ⊆ segment
    column = COLUMN_OF.get(group_by)
    if column is not None:
        coded = seg.cols[column][rows].astype(np.int32)
        return dataclasses.replace(pool, groups=coded, group_names=snap.vocab(column).names)
    values = memo(seg, ("meta", group_by), lambda: _metadata(session, seg, group_by))[rows]
    names, inverse = np.unique(values, return_inverse=True)
    return dataclasses.replace(
        pool, groups=inverse.astype(np.int32), group_names=[str(n) for n in names]
    )


def _metadata(session: Session, seg: Segment, key: str) -> npt.NDArray[Any]:
    """The metadata value `key` of every episode of the segment, aligned with its rows."""
    # The key is checked ([A-Za-z0-9_.-], service/weightsets/schemas.py), so quoting it in a
    # JSON path is safe; each backend reads one text value per row, no document parsed here.
    value: ColumnElement[Any] = (
        func.json_extract(Episode.extra, f'$."{key}"')
        if session.get_bind().dialect.name == "sqlite"
        else Episode.extra.op("->>")(key)
    )
    rows = fetch_tuples(session, select(Episode.id, value).where(Episode.dataset == seg.dataset))
    out = np.full(len(seg), "", dtype=object)
    if rows:
        ids = np.array([r[0] for r in rows], dtype="S32")
        pos = np.searchsorted(seg.cols["id"], ids)
        ok = pos < len(seg)
        ok[ok] = seg.cols["id"][pos[ok]] == ids[ok]
        values = np.array(["" if r[1] is None else str(r[1]) for r in rows], dtype=object)
        out[pos[ok]] = values[ok]
    return out.astype(str)


def _empty(name: str, snap: Snapshot) -> Pool:
    return Pool(
        name,
        np.empty(0, "S32"),
        np.empty(0, np.int32),
        np.empty(0, "S64"),
        np.empty(0),
        snap.tasks.names,
    )


def judgement_of(snap: Snapshot, seg: Segment) -> Judgement:
    return judged_of(snap, seg).judgement


def judged_of(snap: Snapshot, seg: Segment) -> Judged:
    """The relative rules on the index's columns, with the same baseline as every other path
    (scored episodes without an absolute flag, service/scoring/relative.py) and the same
    answer as `statistics.judged` reading the dataset from the database."""
    policy = snap.policy(seg.dataset)

    def make() -> Judged:  # reads memo.COLUMNS_OF["judged"] only: refreshes keep it by them
        c = seg.cols
        scored = np.isin(c["status"], snap.statuses.known(["scored"]))
        absolute = np.uint64(snap.reasons.bits(ABSOLUTE_REASONS))
        member = scored & ((c["flags"] & absolute) == 0) & np.isfinite(c["length"])
        judgement = judge(
            seg.dataset,
            policy.outlier_rule,
            c["length"],
            c["jerk"],
            member,
            c["cameras"],
            tasks=c["task"],
            durations=c["duration"],
            jerk_ratio=policy.jerk_outlier_ratio,
        )
        stored = c["flags"] != 0  # every stored flag reason has a bit; relative ones are not stored
        return Judged(c["id"], scored, judgement, member, c["jerk"], stored)

    return memo(seg, ("judged", *_judged_by(policy)), make)


def _judged_by(policy: Policy) -> tuple[str, float | None]:
    """The policy's parts the relative rules depend on (a Policy with bounds lists is not
    hashable, so memo keys name these)."""
    return policy.outlier_rule, policy.jerk_outlier_ratio


def judgements(
    session: Session, snap: Snapshot, datasets: Sequence[str] | None
) -> dict[str, Judged]:
    """`statistics.judgements` from the index: no read of the datasets' episodes. A dataset
    the index does not hold (it has no episodes) is read from the database."""
    names = list(datasets) if datasets else sorted(snap.segments)
    out: dict[str, Judged] = {}
    for name in names:
        seg = snap.segments.get(name)
        out[name] = judged(session, name) if seg is None else judged_of(snap, seg)
    return out


def judge_with(index: EligibilityIndex | None) -> Judge:
    """The relative judgements a request uses: from `index` once this process has loaded it
    (refreshed like a mix, by the episodes stamped since), else read from the database — a
    curator's page on a fresh replica does not wait for the whole index."""

    def judge(session: Session, datasets: Sequence[str] | None) -> dict[str, Judged]:
        snap = None if index is None else index.loaded(session)
        if snap is None:
            return read_judgements(session, datasets)
        return judgements(session, snap, datasets)

    return judge


def _pool(session: Session, snap: Snapshot, seg: Segment, f: Filters) -> Pool | None:
    """The dataset's eligible episodes under `f`; None when no episode passes the attribute
    filters (embodiment, task, time)."""
    c = seg.cols
    sel = np.ones(len(seg), dtype=bool)
    if f.embodiments:
        sel &= np.isin(c["embodiment"], snap.embodiments.known(f.embodiments))
    if f.tasks:
        sel &= np.isin(c["task"], snap.tasks.known(f.tasks))
    if f.created_after is not None:
        sel &= c["created"] >= micros_of(f.created_after)
    if f.created_before is not None:
        sel &= c["created"] < micros_of(f.created_before)
    if not sel.any():
        return None
    excluded: dict[str, int] = {}
    scored = sel & np.isin(c["status"], snap.statuses.known(["scored"]))
    others = c["status"][sel & ~scored]
    for code, k in zip(*np.unique(others, return_counts=True), strict=True):
        excluded[f"not_scored:{snap.statuses.names[int(code)]}"] = int(k)

    reasons = snap.reasons
    flags = c["flags"].copy()
    j = judgement_of(snap, seg)
    flags[j.length_out] |= np.uint64(1 << reasons.code("length_outlier"))
    flags[j.jerk_out] |= np.uint64(1 << reasons.code("jerk_outlier"))
    flags[j.camera_out] |= np.uint64(1 << reasons.code("camera_missing"))
    keep_failed = (
        f.keep_failed_fraction
        if f.keep_failed_fraction is not None
        else snap.policy(seg.dataset).keep_failed_fraction
    )
    if keep_failed > 0:
        failed = np.uint64(1 << reasons.code(FAILED))
        kept = ((flags & failed) != 0) & (c["fail_u"] < keep_failed)
        flags[kept] &= ~failed
    blocking_names = [r for r in reasons.names if r not in f.tolerate]
    if f.exclude_only is not None:
        blocking_names = [r for r in blocking_names if r in f.exclude_only]
    blocking = np.uint64(reasons.bits(blocking_names))
    keep = c["verdict"] == VERDICTS["keep"]
    drop = c["verdict"] == VERDICTS["drop"]
    blocked = (flags & blocking) != 0
    eligible = scored & (keep | (~drop & ~blocked))

    dropped = scored & drop
    if dropped.any():
        excluded["curator_drop"] = int(dropped.sum())
    rest = scored & blocked & ~keep & ~drop
    for name in sorted(blocking_names):  # counted under the first blocking reason by name
        if not rest.any():
            break
        hit = rest & ((flags & np.uint64(1 << reasons.code(name))) != 0)
        if hit.any():
            excluded[name] = int(hit.sum())
            rest &= ~hit

    rows = np.flatnonzero(eligible)
    pool = Pool(
        seg.dataset,
        c["id"][rows],
        c["task"][rows],
        c["sha256"][rows],
        np.nan_to_num(c["length"][rows], nan=0.0),
        snap.tasks.names,
        excluded,
        outcomes=c["success"][rows],
    )
    if f.trim:
        pool.keep = _keep_ranges(session, seg.dataset, pool)
    return pool


def _keep_ranges(session: Session, dataset: str, pool: Pool) -> np.ndarray:
    """(len(pool), 2) keep ranges without idle head and tail; NaN where none is stored."""
    out = np.full((len(pool), 2), math.nan)
    for col, name in enumerate(("keep_start", "keep_end")):
        rows = fetch_tuples(
            session,
            select(EpisodeMetric.episode_id, EpisodeMetric.value).where(
                EpisodeMetric.dataset == dataset,
                EpisodeMetric.name == name,
                EpisodeMetric.value.is_not(None),
            ),
        )
        if not rows or not len(pool):
            continue
        want = np.array([r[0] for r in rows], dtype="S32")
        pos = np.searchsorted(pool.ids, want)
        ok = pos < len(pool)
        ok[ok] = pool.ids[pos[ok]] == want[ok]
        values = np.array([r[1] for r in rows], dtype=np.float64)
        out[pos[ok], col] = values[ok]
    both = np.isfinite(out).all(axis=1)
    out[~both] = math.nan
    return out


def _quality(session: Session, seg: Segment, snap: Snapshot) -> tuple[float, float]:
    """Success rate and diversity with the dataset report's definitions: successes among the
    episodes with a known outcome, and the mean pairwise distance of the finite fingerprints
    of the same bounded sample (NaN when unknown)."""
    c = seg.cols
    known = c["success"] >= 0
    rate = float(np.mean(c["success"][known] == 1)) if known.any() else math.nan
    fps, _ = vectors(session, seg.dataset, "fingerprint", sample=DIVERSITY_SAMPLE)
    mean = diversity_of(stack_same_width(fps))["mean"]
    return rate, math.nan if mean is None else float(mean)

"""Curation operations: reviews with their audit trail, flag summaries, the worst fraction by
quality, and spot checks compared with the automatic flags (service/curation/spotcheck.py)."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy.orm import Session

from service.auth.repository import names_of
from service.curation import repository, spotcheck
from service.curation.schemas import Ranked, ReviewOut, SpotCheckOut, WorstOut
from service.datasets.statistics import (
    Judge,
    flag_counts,
    flagged_by_reason,
    judgements,
)
from service.db.engine import reading, transaction
from service.db.models import Review, SpotCheck
from service.episodes.flags import BUILTIN_REASONS, REASON_TEXT
from service.episodes.repository import known_reasons, require
from service.errors import NotFound
from service.runtime import Runtime


def review(rt: Runtime, episode_id: str, verdict: str, note: str, reviewer: str) -> ReviewOut:
    with transaction(rt.factory) as s:
        episode = require(s, episode_id)
        return _named(s, [repository.add(s, episode, verdict, note, reviewer)])[0]


def reviews(rt: Runtime, episode_id: str) -> list[ReviewOut]:
    with reading(rt.factory) as s:
        require(s, episode_id)
        return _named(s, repository.history(s, episode_id))


def _named(s: Session, rows: Sequence[Review]) -> list[ReviewOut]:
    names = names_of(s, {r.reviewer for r in rows})
    return [
        ReviewOut.model_validate(r).model_copy(update={"reviewer_name": names.get(r.reviewer, "")})
        for r in rows
    ]


def flags_summary(rt: Runtime, judge: Judge = judgements) -> dict[str, dict[str, int]]:
    with reading(rt.factory) as s:
        return flag_counts(s, judge(s, None))  # None: every dataset


def flag_reasons(rt: Runtime) -> dict[str, str]:
    """Built-in reasons with their explanation; reasons from plug-in scorers say so."""
    with reading(rt.factory) as s:
        extra = known_reasons(s) - BUILTIN_REASONS
    return {
        **REASON_TEXT,
        **{r: "Set by a plug-in scorer; see its documentation." for r in sorted(extra)},
    }


def worst(rt: Runtime, name: str, fraction: float, *, flag: bool) -> WorstOut:
    """The lowest-quality share, worst first; with `flag`, flag it `worst_fraction`."""
    with transaction(rt.factory) if flag else reading(rt.factory) as s:
        ranked = repository.ranked(s, name, fraction)
        if flag:
            repository.replace_worst(s, name, ranked, fraction)
    return WorstOut(
        dataset=name,
        fraction=fraction,
        episodes=[Ranked(episode_id=e, quality=q) for e, q in ranked],
        flagged=len(ranked) if flag else 0,
    )


def create_spot_check(
    rt: Runtime,
    name: str,
    fraction: float,
    seed: int,
    by: str,
    judge: Judge = judgements,
) -> SpotCheckOut:
    with transaction(rt.factory) as s:
        ids = repository.scored_ids(s, name)
        if not ids:
            raise NotFound(f"no scored episodes in dataset {name!r}")
        sample = spotcheck.sample(ids, fraction, seed)
        row = repository.add_spot_check(s, name, fraction, seed, sample, by)
    with reading(rt.factory) as s:  # judged after the write commits: the index reads it too
        return _status(s, row, judge)


def spot_checks(rt: Runtime, name: str, judge: Judge = judgements) -> list[SpotCheckOut]:
    with reading(rt.factory) as s:
        return [_status(s, row, judge) for row in repository.spot_checks(s, name)]


def spot_check(rt: Runtime, check_id: int, judge: Judge = judgements) -> SpotCheckOut:
    with reading(rt.factory) as s:
        row = repository.spot_check(s, check_id)
        if row is None:
            raise NotFound(f"no spot check {check_id}")
        return _status(s, row, judge)


def _status(s: Session, row: SpotCheck, judge: Judge) -> SpotCheckOut:
    by_reason = flagged_by_reason(s, row.dataset, judge(s, [row.dataset])[row.dataset])
    flagged = set().union(*by_reason.values()) if by_reason else set()
    verdicts = repository.current_verdicts(s, row.dataset)
    return SpotCheckOut.model_validate(
        {
            "id": row.id,
            "dataset": row.dataset,
            "fraction": row.fraction,
            "seed": row.seed,
            "episode_ids": row.episode_ids,
            **spotcheck.statistics(row.episode_ids, flagged, verdicts),
        }
    )

"""Curators' worklists: flag counts, the worst fraction by quality, spot-check samples."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field
from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from service.api.deps import Reader, Reviewer, RuntimeDep
from service.curation import repository, spotcheck
from service.datasets.statistics import dataset_names, flagged_by_reason
from service.db import generation
from service.db.engine import reading, transaction
from service.db.models import Episode, EpisodeFlag, EpisodeMetric, SpotCheck
from service.episodes.flags import BUILTIN_REASONS, REASON_TEXT
from service.episodes.repository import known_reasons
from service.errors import NotFound

router = APIRouter(tags=["curation"])
WORST = "worst_fraction"


@router.get("/flags/summary", summary="Flagged episodes by dataset and reason")
def flags_summary(rt: RuntimeDep, _: Reader) -> dict[str, dict[str, int]]:
    with reading(rt.factory) as s:
        return {
            name: {r: len(ids) for r, ids in sorted(flagged_by_reason(s, name).items())}
            for name in dataset_names(s)
        }


@router.get("/flags/reasons", summary="Every flag reason in plain words")
def flag_reasons(rt: RuntimeDep, _: Reader) -> dict[str, str]:
    """Built-in reasons with their explanation; reasons from plug-in scorers say so."""
    with reading(rt.factory) as s:
        extra = known_reasons(s) - BUILTIN_REASONS
    return {
        **REASON_TEXT,
        **{r: "Set by a plug-in scorer; see its documentation." for r in sorted(extra)},
    }


def _ranked(s: Session, dataset: str, fraction: float) -> list[tuple[str, float]]:
    rows = s.execute(
        select(EpisodeMetric.episode_id, EpisodeMetric.value)
        .where(EpisodeMetric.dataset == dataset, EpisodeMetric.name == "quality")
        .where(EpisodeMetric.value.is_not(None))
        .order_by(EpisodeMetric.value, EpisodeMetric.episode_id)
    ).all()
    k = max(1, round(len(rows) * fraction)) if rows else 0
    return [(eid, float(v or 0.0)) for eid, v in rows[:k]]


class WorstOut(BaseModel):
    dataset: str
    fraction: float
    episodes: list[dict[str, Any]]
    flagged: int = Field(0, description="with POST: episodes now flagged worst_fraction")


@router.get("/datasets/{name}/worst", response_model=WorstOut)
def worst(
    rt: RuntimeDep, _: Reader, name: str, fraction: Annotated[float, Query(gt=0, le=1)] = 0.1
) -> WorstOut:
    """The lowest-quality share of the dataset (course exercise 2), worst first."""
    with reading(rt.factory) as s:
        ranked = _ranked(s, name, fraction)
    return WorstOut(
        dataset=name,
        fraction=fraction,
        episodes=[{"episode_id": e, "quality": q} for e, q in ranked],
    )


@router.post("/datasets/{name}/worst", response_model=WorstOut)
def flag_worst(
    rt: RuntimeDep, _: Reviewer, name: str, fraction: Annotated[float, Query(gt=0, le=1)] = 0.1
) -> WorstOut:
    """Flag the worst share `worst_fraction` in one step (replacing an earlier such flagging)."""
    with transaction(rt.factory) as s:
        ranked = _ranked(s, name, fraction)
        in_dataset = select(Episode.id).where(Episode.dataset == name)
        before = s.scalars(
            select(EpisodeFlag.episode_id).where(
                EpisodeFlag.reason == WORST, EpisodeFlag.episode_id.in_(in_dataset)
            )
        ).all()
        s.execute(
            delete(EpisodeFlag).where(
                EpisodeFlag.reason == WORST, EpisodeFlag.episode_id.in_(in_dataset)
            )
        )
        for eid, q in ranked:
            s.add(
                EpisodeFlag(
                    episode_id=eid,
                    reason=WORST,
                    value=q,
                    threshold=ranked[-1][1],
                    detail=f"in the worst {fraction:.0%} of {name} by quality",
                    scorer="curation",
                    scorer_version="1",
                )
            )
        generation.bump(s, {*before, *(eid for eid, _ in ranked)})
    return WorstOut(
        dataset=name,
        fraction=fraction,
        episodes=[{"episode_id": e, "quality": q} for e, q in ranked],
        flagged=len(ranked),
    )


class SpotCheckIn(BaseModel):
    fraction: float = Field(0.05, gt=0, le=1, description="share of scored episodes to review")
    seed: int = 0


@router.post("/datasets/{name}/spot-checks", status_code=201)
def create_spot_check(
    rt: RuntimeDep, key: Reviewer, name: str, body: SpotCheckIn
) -> dict[str, Any]:
    """Draw a reproducible uniform sample of the dataset's scored episodes (course 86.5, 6)."""
    with transaction(rt.factory) as s:
        ids = list(
            s.scalars(
                select(Episode.id)
                .where(Episode.dataset == name, Episode.status == "scored")
                .order_by(Episode.id)
            )
        )
        if not ids:
            raise NotFound(f"no scored episodes in dataset {name!r}")
        row = SpotCheck(
            dataset=name,
            fraction=body.fraction,
            seed=body.seed,
            episode_ids=spotcheck.sample(ids, body.fraction, body.seed),
            created_by=key.id,
        )
        s.add(row)
        s.flush()
        return _status(s, row)


@router.get("/datasets/{name}/spot-checks", summary="A dataset's spot checks, newest first")
def list_spot_checks(rt: RuntimeDep, _: Reader, name: str) -> list[dict[str, Any]]:
    with reading(rt.factory) as s:
        rows = s.scalars(
            select(SpotCheck).where(SpotCheck.dataset == name).order_by(SpotCheck.id.desc())
        ).all()
        return [_status(s, row) for row in rows]


@router.get("/spot-checks/{check_id}")
def spot_check(rt: RuntimeDep, _: Reader, check_id: int) -> dict[str, Any]:
    """Progress, and how the reviews so far compare with the automatic flags."""
    with reading(rt.factory) as s:
        row = s.get(SpotCheck, check_id)
        if row is None:
            raise NotFound(f"no spot check {check_id}")
        return _status(s, row)


def _status(s: Session, row: SpotCheck) -> dict[str, Any]:
    by_reason = flagged_by_reason(s, row.dataset)
    flagged = set().union(*by_reason.values()) if by_reason else set()
    verdicts = repository.current_verdicts(s, row.dataset)
    return {
        "id": row.id,
        "dataset": row.dataset,
        "fraction": row.fraction,
        "seed": row.seed,
        "episode_ids": row.episode_ids,
        **spotcheck.statistics(row.episode_ids, flagged, verdicts),
    }

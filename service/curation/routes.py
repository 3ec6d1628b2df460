"""Curation endpoints: reviews, flag summaries and explanations, the worst fraction by
quality, and spot checks."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query

from service.api.deps import JudgeDep, Reader, Reviewer, RuntimeDep
from service.curation import service
from service.curation.schemas import ReviewIn, ReviewOut, SpotCheckIn, SpotCheckOut, WorstOut

router = APIRouter(tags=["curation"])
Fraction = Annotated[float, Query(gt=0, le=1)]


@router.post("/episodes/{episode_id}/review", response_model=ReviewOut, status_code=201)
def review(rt: RuntimeDep, key: Reviewer, episode_id: str, body: ReviewIn) -> ReviewOut:
    """Record a verdict; the history keeps who decided what, when, and what it replaced."""
    return service.review(rt, episode_id, body.verdict, body.note, key.id)


@router.get("/episodes/{episode_id}/reviews", response_model=list[ReviewOut])
def reviews(rt: RuntimeDep, _: Reader, episode_id: str) -> list[ReviewOut]:
    return service.reviews(rt, episode_id)


@router.get("/flags/summary", summary="Flagged episodes by dataset and reason")
def flags_summary(rt: RuntimeDep, _: Reader, judge: JudgeDep) -> dict[str, dict[str, int]]:
    return service.flags_summary(rt, judge)


@router.get("/flags/reasons", summary="Every flag reason in plain words")
def flag_reasons(rt: RuntimeDep, _: Reader) -> dict[str, str]:
    """Built-in reasons with their explanation; reasons from plug-in scorers say so."""
    return service.flag_reasons(rt)


@router.get("/datasets/{name}/worst", response_model=WorstOut)
def worst(rt: RuntimeDep, _: Reader, name: str, fraction: Fraction = 0.1) -> WorstOut:
    """The lowest-quality share of the dataset (course exercise 2), worst first."""
    return service.worst(rt, name, fraction, flag=False)


@router.post("/datasets/{name}/worst", response_model=WorstOut)
def flag_worst(rt: RuntimeDep, _: Reviewer, name: str, fraction: Fraction = 0.1) -> WorstOut:
    """Flag the worst share `worst_fraction` in one step (replacing an earlier such flagging)."""
    return service.worst(rt, name, fraction, flag=True)


@router.post("/datasets/{name}/spot-checks", status_code=201, response_model=SpotCheckOut)
def create_spot_check(
    rt: RuntimeDep, key: Reviewer, judge: JudgeDep, name: str, body: SpotCheckIn
) -> SpotCheckOut:
    """Draw a reproducible uniform sample of the dataset's scored episodes (course 86.5, 6)."""
    return service.create_spot_check(rt, name, body.fraction, body.seed, key.id, judge)


@router.get(
    "/datasets/{name}/spot-checks",
    response_model=list[SpotCheckOut],
    summary="A dataset's spot checks, newest first",
)
def list_spot_checks(rt: RuntimeDep, _: Reader, judge: JudgeDep, name: str) -> list[SpotCheckOut]:
    return service.spot_checks(rt, name, judge)


@router.get("/spot-checks/{check_id}", response_model=SpotCheckOut)
def spot_check(
    rt: RuntimeDep,
    _: Reader,
    judge: JudgeDep,
    check_id: Annotated[int, Path(ge=1, le=2**31 - 1)],
) -> SpotCheckOut:
    """Progress, and how the reviews so far compare with the automatic flags."""
    return service.spot_check(rt, check_id, judge)

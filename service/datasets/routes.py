"""Dataset endpoints: topic mapping, quality policy, rescoring, report, normalisation, compare."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import PlainTextResponse

from service.api.deps import Admin, JudgeDep, Reader, RuntimeDep
from service.datasets import service
from service.datasets.report import render_text
from service.datasets.schemas import (
    CompareOut,
    DatasetConfigIn,
    DatasetConfigOut,
    DatasetSummary,
    NormalizationOut,
    PolicyOut,
    ReportOut,
    RescoreOut,
)
from service.scoring.policy import Policy

router = APIRouter(tags=["datasets"])


@router.get("/datasets", response_model=list[DatasetSummary])
def list_datasets(rt: RuntimeDep, _: Reader) -> list[DatasetSummary]:
    return service.summaries(rt)


@router.get(
    "/datasets/compare",
    response_model=CompareOut,
    summary="Compare two datasets' action distributions",
)
def compare_datasets(rt: RuntimeDep, _: Reader, a: str, b: str, seed: int = 0) -> CompareOut:
    return CompareOut.model_validate(service.compare_datasets(rt, a, b, seed))


@router.get(
    "/datasets/{name}/report",
    response_model=ReportOut,
    summary="Dataset quality report (JSON or ?format=text)",
    responses={200: {"content": {"text/plain": {}}}},
)
def report(
    rt: RuntimeDep,
    _: Reader,
    judge: JudgeDep,
    name: str,
    format: Literal["json", "text"] = "json",
) -> ReportOut | PlainTextResponse:
    rep = service.report(rt, name, judge)
    if format == "text":
        return PlainTextResponse(render_text(rep))
    return ReportOut.model_validate(rep)


@router.get(
    "/datasets/{name}/normalization",
    response_model=NormalizationOut,
    summary="Per-dimension action statistics",
)
def normalization(rt: RuntimeDep, _: Reader, judge: JudgeDep, name: str) -> NormalizationOut:
    """Mean/std/min/max (exact) and q01/q99 (sampled) over scored, unflagged episodes."""
    return NormalizationOut.model_validate(service.normalization(rt, name, judge))


@router.get("/datasets/{name}/config", response_model=DatasetConfigOut)
def get_config(rt: RuntimeDep, _: Reader, name: str) -> DatasetConfigOut:
    """The dataset's topic mapping (the convention's defaults when none was set)."""
    return service.config(rt, name)


@router.put("/datasets/{name}/config", response_model=DatasetConfigOut)
def put_config(
    rt: RuntimeDep,
    _: Admin,
    name: str,
    body: DatasetConfigIn,
    dry_run: Annotated[
        bool, Query(description="decode the stored episodes under it; change nothing")
    ] = False,
) -> DatasetConfigOut:
    """Set which topics/fields hold actions and observations and where labels live; tried on
    the dataset's most recent stored episodes first (refused when none decodes), then stored
    and the dataset re-scored."""
    return service.set_config(rt, name, body, dry_run=dry_run)


@router.get("/datasets/{name}/policy", response_model=PolicyOut)
def get_policy(rt: RuntimeDep, _: Reader, name: str) -> PolicyOut:
    return service.policy(rt, name)


@router.put("/datasets/{name}/policy", response_model=PolicyOut)
def put_policy(rt: RuntimeDep, _: Admin, name: str, body: Policy) -> PolicyOut:
    """Replace the dataset's quality policy; its episodes are re-scored in the background."""
    return service.set_policy(rt, name, body)


@router.post("/datasets/{name}/rescore", response_model=RescoreOut, status_code=202)
def rescore(rt: RuntimeDep, _: Admin, name: str) -> RescoreOut:
    """Queue re-scoring of the dataset's episodes (no re-upload needed)."""
    return RescoreOut(dataset=name, jobs=service.rescore(rt, name))

"""Dataset endpoints: topic mapping, quality policy, rescoring, report, normalisation, compare."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, Field
from sqlalchemy import func, select

from service.api.deps import Admin, Reader, RuntimeDep
from service.datasets import repository, statistics
from service.datasets.compare import compare, normalisation
from service.datasets.report import build_report, render_text
from service.db.engine import reading, transaction
from service.db.models import DatasetConfig, Episode
from service.errors import NotFound
from service.jobs.queue import enqueue_rescore
from service.scoring.policy import Policy

router = APIRouter(tags=["datasets"])


class LabelRef(BaseModel):
    record: str = Field(min_length=1, max_length=200, description="a Metadata record's name")
    key: str = Field(min_length=1, max_length=200, description="the key inside it")


Label = Literal["task", "success", "embodiment", "robot_id", "operator"]


class DatasetConfigIn(BaseModel):
    action_topic: str = Field(repository.DEFAULT_ACTION_TOPIC, min_length=1, max_length=500)
    action_field: str | None = Field(
        None, max_length=500, description="dotted field path, e.g. `position`; null flattens"
    )
    observation_topic: str = Field(
        repository.DEFAULT_OBSERVATION_TOPIC, min_length=1, max_length=500
    )
    observation_field: str | None = Field(None, max_length=500)
    labels: dict[Label, LabelRef] | None = Field(
        None,
        description="where the recorder writes labels the `episode` record does not hold, "
        'e.g. {"success": {"record": "final_metadata", "key": "success"}}; applied at '
        "upload and on rescore (query parameters still win)",
    )


class DatasetConfigOut(DatasetConfigIn):
    name: str

    @classmethod
    def of(cls, row: DatasetConfig) -> DatasetConfigOut:
        return cls(
            name=row.name,
            action_topic=row.action_topic,
            action_field=row.action_field,
            observation_topic=row.observation_topic,
            observation_field=row.observation_field,
            labels={k: LabelRef(**v) for k, v in row.labels.items()} if row.labels else None,
        )


class PolicyOut(BaseModel):
    dataset: str
    version: int
    policy: Policy
    rescore_jobs: int = Field(0, description="scoring jobs queued by this change")


class DatasetSummary(BaseModel):
    name: str
    episodes: int
    by_status: dict[str, int]
    policy_version: int


class RescoreOut(BaseModel):
    dataset: str
    jobs: int


def _exists(s: Any, name: str) -> None:
    if s.scalar(select(Episode.id).where(Episode.dataset == name).limit(1)) is None:
        raise NotFound(f"no episodes in dataset {name!r}")


@router.get("/datasets", response_model=list[DatasetSummary])
def list_datasets(rt: RuntimeDep, _: Reader) -> list[DatasetSummary]:
    with reading(rt.factory) as s:
        rows = s.execute(
            select(Episode.dataset, Episode.status, func.count()).group_by(
                Episode.dataset, Episode.status
            )
        ).all()
        by: dict[str, dict[str, int]] = {}
        for name, status, n in rows:
            by.setdefault(name, {})[status] = int(n)
        return [
            DatasetSummary(
                name=name,
                episodes=sum(st.values()),
                by_status=st,
                policy_version=repository.get_config(s, name).policy_version or 1,
            )
            for name, st in sorted(by.items())
        ]


@router.get("/datasets/compare", summary="Compare two datasets' action distributions")
def compare_datasets(rt: RuntimeDep, _: Reader, a: str, b: str, seed: int = 0) -> dict[str, Any]:
    with reading(rt.factory) as s:
        samples = []
        for name in (a, b):
            _exists(s, name)
            rows, _n = statistics.vectors(
                s, name, "action_sample", sample=statistics.SAMPLE_EPISODES, seed=seed
            )
            dims = _dims(s, name)
            samples.append(_rows(rows, dims))
    return compare(samples[0], samples[1], a, b)


def _dims(s: Any, name: str) -> int:
    stacked = statistics.moments_rows(s, name, sample=50)
    return stacked.shape[1] // 5 if stacked.size else 0


def _rows(rows: list[Any], dims: int) -> Any:
    import numpy as np

    if dims == 0:
        return np.empty((0, 0))
    parts = [r.reshape(-1, dims) for r in rows if r.size % dims == 0]
    return np.concatenate(parts) if parts else np.empty((0, dims))


@router.get("/datasets/{name}/report", summary="Dataset quality report (JSON or ?format=text)")
def report(rt: RuntimeDep, _: Reader, name: str, format: Literal["json", "text"] = "json") -> Any:
    with reading(rt.factory) as s:
        _exists(s, name)
        rep = build_report(statistics.report_input(s, name))
    if format == "text":
        return PlainTextResponse(render_text(rep))
    return rep


@router.get("/datasets/{name}/normalization", summary="Per-dimension action statistics")
def normalization(rt: RuntimeDep, _: Reader, name: str) -> dict[str, Any]:
    """Mean/std/min/max (exact) and q01/q99 (sampled) over scored, unflagged episodes."""
    with reading(rt.factory) as s:
        _exists(s, name)
        stacked = statistics.moments_rows(s, name, unflagged=True)
        dims = stacked.shape[1] // 5 if stacked.size else 0
        rows, _n = statistics.vectors(
            s, name, "action_sample", unflagged=True, sample=statistics.SAMPLE_EPISODES
        )
        names = statistics.dimension_names(s, name).get("action", [])
    return {"dataset": name, **normalisation(stacked, _rows(rows, dims), names)}


@router.get("/datasets/{name}/config", response_model=DatasetConfigOut)
def get_config(rt: RuntimeDep, _: Reader, name: str) -> DatasetConfigOut:
    """The dataset's topic mapping (the convention's defaults when none was set)."""
    with reading(rt.factory) as s:
        return DatasetConfigOut.of(repository.get_config(s, name))


@router.put("/datasets/{name}/config", response_model=DatasetConfigOut)
def put_config(rt: RuntimeDep, _: Admin, name: str, body: DatasetConfigIn) -> DatasetConfigOut:
    """Set which topics/fields hold actions and observations; re-scores the dataset."""
    with transaction(rt.factory) as s:
        row = repository.put_config(
            s,
            name,
            action_topic=body.action_topic,
            action_field=body.action_field or None,
            observation_topic=body.observation_topic,
            observation_field=body.observation_field or None,
            labels={k: v.model_dump() for k, v in body.labels.items()} if body.labels else None,
        )
        enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)
        return DatasetConfigOut.of(row)


@router.get("/datasets/{name}/policy", response_model=PolicyOut)
def get_policy(rt: RuntimeDep, _: Reader, name: str) -> PolicyOut:
    with reading(rt.factory) as s:
        cfg = repository.get_config(s, name)
        return PolicyOut(
            dataset=name, version=cfg.policy_version or 1, policy=repository.policy_of(cfg)
        )


@router.put("/datasets/{name}/policy", response_model=PolicyOut)
def put_policy(rt: RuntimeDep, _: Admin, name: str, body: Policy) -> PolicyOut:
    """Replace the dataset's quality policy; its episodes are re-scored in the background."""
    with transaction(rt.factory) as s:
        cfg = repository.put_policy(s, name, body)
        jobs = enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)
        return PolicyOut(dataset=name, version=cfg.policy_version, policy=body, rescore_jobs=jobs)


@router.post("/datasets/{name}/rescore", response_model=RescoreOut, status_code=202)
def rescore(rt: RuntimeDep, _: Admin, name: str) -> RescoreOut:
    """Queue re-scoring of the dataset's episodes (no re-upload needed)."""
    with transaction(rt.factory) as s:
        _exists(s, name)
        jobs = enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)
    return RescoreOut(dataset=name, jobs=jobs)

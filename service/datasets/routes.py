"""Dataset topic mapping: `GET/PUT /datasets/{name}/config`."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel, Field

from service.api.deps import Admin, Reader, RuntimeDep
from service.datasets import repository
from service.db.engine import transaction
from service.db.models import DatasetConfig

router = APIRouter(tags=["datasets"])


class DatasetConfigIn(BaseModel):
    action_topic: str = Field(repository.DEFAULT_ACTION_TOPIC, min_length=1, max_length=500)
    action_field: str | None = Field(
        None, max_length=500, description="dotted field path, e.g. `position`; null flattens"
    )
    observation_topic: str = Field(
        repository.DEFAULT_OBSERVATION_TOPIC, min_length=1, max_length=500
    )
    observation_field: str | None = Field(None, max_length=500)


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
        )


@router.get("/datasets/{name}/config", response_model=DatasetConfigOut)
def get_config(rt: RuntimeDep, _: Reader, name: str) -> DatasetConfigOut:
    """The dataset's topic mapping (the convention's defaults when none was set)."""
    with transaction(rt.factory) as s:
        return DatasetConfigOut.of(repository.get_config(s, name))


@router.put("/datasets/{name}/config", response_model=DatasetConfigOut)
def put_config(rt: RuntimeDep, _: Admin, name: str, body: DatasetConfigIn) -> DatasetConfigOut:
    """Set which topics/fields hold actions and observations; applies to episodes scored next."""
    with transaction(rt.factory) as s:
        row = repository.put_config(
            s,
            name,
            action_topic=body.action_topic,
            action_field=body.action_field or None,
            observation_topic=body.observation_topic,
            observation_field=body.observation_field or None,
        )
        return DatasetConfigOut.of(row)

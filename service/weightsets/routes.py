"""Weight-set endpoints: versioned mixture weights for `GET /mix?strategy=weights`."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query

from service.api.deps import Reader, Reviewer, RuntimeDep
from service.weightsets import service
from service.weightsets.schemas import LearnIn, LearnJobOut, WeightSetIn, WeightSetOut

router = APIRouter(tags=["mixing"])
Name = Annotated[str, Path(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_.\-]+$")]


@router.get("/weight-sets", response_model=list[WeightSetOut], summary="Every set, latest version")
def list_sets(rt: RuntimeDep, _: Reader) -> list[WeightSetOut]:
    return service.listing(rt)


@router.put(
    "/weight-sets/{name}",
    response_model=WeightSetOut,
    status_code=201,
    summary="Store a new version of a weight set",
)
def put_set(rt: RuntimeDep, key: Reviewer, name: Name, body: WeightSetIn) -> WeightSetOut:
    """Each PUT adds a version; earlier versions, and the manifests that used them, never
    change. `GET /mix?strategy=weights&weight_set=NAME` uses the latest unless
    `weight_set_version` is given."""
    return service.put(rt, name, body, key.id)


@router.get("/weight-sets/{name}", response_model=WeightSetOut, summary="One set")
def get_set(
    rt: RuntimeDep,
    _: Reader,
    name: Name,
    version: Annotated[
        int | None, Query(ge=1, le=2**31 - 1, description="default: the latest")
    ] = None,
) -> WeightSetOut:
    return service.get(rt, name, version)


@router.get(
    "/weight-sets/{name}/versions",
    response_model=list[WeightSetOut],
    summary="Every version of a set, oldest first",
)
def set_versions(rt: RuntimeDep, _: Reader, name: Name) -> list[WeightSetOut]:
    return service.versions(rt, name)


@router.post(
    "/weight-sets/{name}/learn",
    response_model=LearnJobOut,
    status_code=202,
    summary="Learn weights from the stored streams (a job); the result is the set's next version",
)
def learn(rt: RuntimeDep, key: Reviewer, name: Name, body: LearnIn) -> LearnJobOut:
    """A CPU stand-in for Re-Mix: excess-loss reweighting with a shared linear
    behaviour-cloning proxy over a seeded sample of each group's eligible episodes (what it
    can and cannot stand in for: docs/mixing.md). Poll the job at its `links.self`."""
    return service.learn(rt, name, body, key.id)


@router.get(
    "/weight-sets/{name}/learn/{job_id}",
    response_model=LearnJobOut,
    summary="A learning job: its state, and when done the version it stored",
)
def learn_job(
    rt: RuntimeDep, _: Reader, name: Name, job_id: Annotated[int, Path(ge=1, le=2**31 - 1)]
) -> LearnJobOut:
    return service.learn_job(rt, name, job_id)

"""Weight-set endpoints: versioned mixture weights for `GET /mix?strategy=weights`."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query

from service.api.deps import Reader, Reviewer, RuntimeDep
from service.weightsets import service
from service.weightsets.schemas import WeightSetIn, WeightSetOut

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
    version: Annotated[int | None, Query(ge=1, description="default: the latest")] = None,
) -> WeightSetOut:
    return service.get(rt, name, version)


@router.get(
    "/weight-sets/{name}/versions",
    response_model=list[WeightSetOut],
    summary="Every version of a set, oldest first",
)
def set_versions(rt: RuntimeDep, _: Reader, name: Name) -> list[WeightSetOut]:
    return service.versions(rt, name)

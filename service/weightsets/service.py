"""Weight sets: store a version, read one (the latest by default), list them."""

from __future__ import annotations

from service.db.engine import reading, transaction
from service.db.models import WeightSet
from service.errors import NotFound
from service.runtime import Runtime
from service.weightsets import repository
from service.weightsets.schemas import WeightSetIn, WeightSetOut


def out(row: WeightSet) -> WeightSetOut:
    total = sum(row.weights.values())
    return WeightSetOut.model_validate(
        {
            "name": row.name,
            "version": row.version,
            "group_by": row.group_by,
            "weights": row.weights,
            "normalized": {k: w / total for k, w in sorted(row.weights.items())},
            "source": row.source,
            "notes": row.notes,
            "provenance": row.provenance,
            "created_by": row.created_by,
            "created_at": row.created_at,
        }
    )


def put(rt: Runtime, name: str, body: WeightSetIn, by: str) -> WeightSetOut:
    with transaction(rt.factory) as s:
        row = repository.add(
            s,
            name,
            body.group_by,
            dict(sorted(body.weights.items())),
            source=body.source,
            notes=body.notes,
            created_by=by,
        )
        return out(row)


def get(rt: Runtime, name: str, version: int | None) -> WeightSetOut:
    with reading(rt.factory) as s:
        row = repository.get(s, name, version)
        if row is None:
            which = f" version {version}" if version is not None else ""
            raise NotFound(f"no weight set {name!r}{which}")
        return out(row)


def versions(rt: Runtime, name: str) -> list[WeightSetOut]:
    with reading(rt.factory) as s:
        rows = repository.versions(s, name)
        if not rows:
            raise NotFound(f"no weight set {name!r}")
        return [out(r) for r in rows]


def listing(rt: Runtime) -> list[WeightSetOut]:
    with reading(rt.factory) as s:
        return [out(r) for r in repository.latest_all(s)]

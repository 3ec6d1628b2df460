"""Weight sets: store a version, read one (the latest by default), list them."""

from __future__ import annotations

from service.db.engine import reading, transaction
from service.db.models import Job, WeightSet
from service.errors import NotFound
from service.jobs import queue
from service.runtime import Runtime
from service.weightsets import repository, training
from service.weightsets.schemas import LearnIn, LearnJobOut, WeightSetIn, WeightSetOut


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


def learn(rt: Runtime, name: str, body: LearnIn, by: str) -> LearnJobOut:
    """Queue the learner; a worker runs it and stores the result as the set's next version."""
    payload = {"name": name, **body.model_dump(), "created_by": by}
    with transaction(rt.factory) as s:
        job = queue.enqueue_task(s, training.KIND, payload, max_attempts=rt.settings.max_attempts)
        return _job_out(job)


def learn_job(rt: Runtime, name: str, job_id: int) -> LearnJobOut:
    with reading(rt.factory) as s:
        job = queue.get(s, job_id)
        if job is None or job.kind != training.KIND or (job.payload or {}).get("name") != name:
            raise NotFound(f"no learning job {job_id} for weight set {name!r}")
        return _job_out(job)


def _job_out(job: Job) -> LearnJobOut:
    name = str((job.payload or {}).get("name", ""))
    return LearnJobOut(
        id=job.id,
        name=name,
        state=job.state,
        attempts=job.attempts or 0,
        error=job.last_error,
        result=job.result,
        created_at=job.created_at,
        finished_at=job.finished_at,
        links={"self": f"/weight-sets/{name}/learn/{job.id}", "set": f"/weight-sets/{name}"},
    )

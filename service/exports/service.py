"""Start an export (or find the one already made for the same manifest and options), read
its state, serve its archive."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.db.engine import reading, transaction
from service.db.models import Export
from service.errors import Conflict, NotFound
from service.exports import job, repository
from service.exports.schemas import ExportIn, ExportOut
from service.jobs import queue
from service.mixing import repository as mixes
from service.runtime import Runtime


def export_id(mix_id: str, options: dict[str, Any]) -> str:
    canonical = json.dumps(
        {"mix": mix_id, "options": options, "writer": job.WRITER_VERSION},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(canonical.encode()).hexdigest()


def _settle(session: Session, row: Export) -> Export:
    """An export whose job the reaper failed (its worker died each attempt) is failed too."""
    if row.state in ("queued", "running") and row.job_id is not None:
        j = queue.get(session, row.job_id)
        if j is not None and j.state == "failed":
            row.state, row.error = "failed", j.last_error
    return row


def out(row: Export) -> ExportOut:
    links = {"self": f"/exports/{row.id}", "mix": f"/mixes/{row.mix_id}"}
    if row.state == "done":
        links["archive"] = f"/exports/{row.id}/archive"
    return ExportOut(
        id=row.id,
        mix_id=row.mix_id,
        format=row.format,
        options=row.options,
        state=row.state,
        progress={"done": row.done, "total": row.total},
        sha256=row.sha256,
        size_bytes=row.size_bytes,
        report=row.report,
        error=row.error,
        created_at=row.created_at,
        finished_at=row.finished_at,
        links=links,
    )


def start(rt: Runtime, mix_id: str, body: ExportIn, by: str) -> tuple[ExportOut, bool]:
    """(the export, whether a job was queued now). The same manifest and options name the
    same export: a finished or running one is returned as it is, a failed one starts over."""
    try:
        return _start(rt, mix_id, body, by)
    except IntegrityError:  # a concurrent request created the same export first: it stands
        return _start(rt, mix_id, body, by)


def _start(rt: Runtime, mix_id: str, body: ExportIn, by: str) -> tuple[ExportOut, bool]:
    options = body.model_dump()
    eid = export_id(mix_id, options)
    with transaction(rt.factory) as s:
        if mixes.stored(s, mix_id) is None:
            raise NotFound(f"no stored mix {mix_id!r} (store one with POST /mixes)")
        row = repository.get(s, eid)
        if row is not None:
            _settle(s, row)
        if row is not None and row.state != "failed":
            return out(row), False
        j = queue.enqueue_task(
            s, job.KIND, {"export_id": eid}, max_attempts=rt.settings.max_attempts
        )
        if row is None:
            row = Export(
                id=eid,
                mix_id=mix_id,
                format=body.format,
                options=options,
                state="queued",
                job_id=j.id,
                done=0,
                total=0,
                created_by=by,
            )
            s.add(row)
        else:
            row.state, row.job_id, row.error, row.done, row.finished_at = (
                "queued",
                j.id,
                None,
                0,
                None,
            )
        s.flush()
        return out(row), True


def one(rt: Runtime, eid: str) -> ExportOut:
    with reading(rt.factory) as s:
        row = repository.get(s, eid)
        if row is None:
            raise NotFound(f"no export {eid!r}")
        return out(_settle(s, row))


def of_mix(rt: Runtime, mix_id: str) -> list[ExportOut]:
    with reading(rt.factory) as s:
        if mixes.stored(s, mix_id) is None:
            raise NotFound(f"no stored mix {mix_id!r}")
        return [out(_settle(s, r)) for r in repository.of_mix(s, mix_id)]


def archive(rt: Runtime, eid: str) -> Export:
    with reading(rt.factory) as s:
        row = repository.get(s, eid)
        if row is None:
            raise NotFound(f"no export {eid!r}")
        if row.state != "done" or row.sha256 is None:
            raise Conflict(f"export {eid} is {row.state}; its archive exists once it is done")
        s.expunge(row)
        return row

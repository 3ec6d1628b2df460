"""`GET /events`: a server-sent event stream of episode changes, resumable with Last-Event-ID."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import StreamingResponse

from service.api.deps import Reader, RuntimeDep
from service.events import service

router = APIRouter(tags=["events"])
POLL_S = 0.5
HEARTBEAT_S = 15.0


@router.get("/events", summary="Server-sent events: uploaded, scored, flagged, failed, reviewed")
async def events(
    request: Request,
    rt: RuntimeDep,
    _: Reader,
    last_event_id: Annotated[str | None, Header()] = None,
    since: Annotated[
        int | None, Query(description="start after this event id (default: only new events)")
    ] = None,
) -> StreamingResponse:
    if last_event_id is not None and last_event_id.isdigit():
        start = await anyio.to_thread.run_sync(service.start, rt, int(last_event_id))
    elif since is not None:
        start = await anyio.to_thread.run_sync(service.start, rt, since)
    else:
        start = await anyio.to_thread.run_sync(service.latest, rt)

    async def stream() -> AsyncIterator[bytes]:
        last = start
        idle = 0.0
        yield b": connected\n\n"
        while not await request.is_disconnected():
            batch = await anyio.to_thread.run_sync(service.after, rt, last)
            for event_id, kind, data in batch:
                last = event_id
                yield f"id: {event_id}\nevent: {kind}\ndata: {data}\n\n".encode()
            if batch:
                idle = 0.0
                continue
            await asyncio.sleep(POLL_S)
            idle += POLL_S
            if idle >= HEARTBEAT_S:  # keeps proxies from closing an idle stream
                idle = 0.0
                yield b": heartbeat\n\n"

    return StreamingResponse(
        stream(),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )

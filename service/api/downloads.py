"""A stored blob as an HTTP download: the whole file or one byte range (RFC 9110 §14)."""

from __future__ import annotations

from fastapi.responses import StreamingResponse

from service.errors import RangeNotSatisfiable
from service.storage.blobs import BlobStore


def parse_range(header: str | None, size: int) -> tuple[int, int] | None:
    """Return [start, end) for a single satisfiable range; None to send the whole body."""
    if not header:
        return None
    unit, _, spec = header.partition("=")
    if unit.strip().lower() != "bytes" or "," in spec:
        return None  # unknown units and multi-range requests may be answered in full
    first, dash, last = spec.strip().partition("-")
    unsatisfiable = RangeNotSatisfiable(
        f"range {header!r} is outside the {size}-byte file",
        headers={"Content-Range": f"bytes */{size}"},
    )
    try:
        if not dash:
            return None
        if first == "":
            suffix = int(last)
            if suffix <= 0:
                raise unsatisfiable
            return max(0, size - suffix), size
        start = int(first)
        end = int(last) + 1 if last else size
    except ValueError:
        return None  # a malformed Range header is ignored, as the RFC allows
    if start < 0 or start >= size or end <= start:
        raise unsatisfiable
    return start, min(end, size)


def blob_response(
    blobs: BlobStore,
    sha256: str,
    size: int,
    range_header: str | None,
    *,
    filename: str,
    media_type: str = "application/octet-stream",
) -> StreamingResponse:
    span = parse_range(range_header, size)
    start, end = span if span is not None else (0, size)
    headers = {
        "Accept-Ranges": "bytes",
        "Content-Length": str(end - start),
        "ETag": f'"{sha256}"',
        "Content-Disposition": f'attachment; filename="{filename}"',
    }
    if span is not None:
        headers["Content-Range"] = f"bytes {start}-{end - 1}/{size}"
    return StreamingResponse(
        blobs.read_range(sha256, start, end),
        status_code=206 if span is not None else 200,
        media_type=media_type,
        headers=headers,
    )

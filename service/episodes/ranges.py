"""HTTP Range parsing for downloads (RFC 9110 §14): one byte range, or none."""

from __future__ import annotations

from service.errors import RangeNotSatisfiable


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

"""Query-parameter parsing shared by every domain's routes."""

from __future__ import annotations

import datetime as dt

from service.errors import Unprocessable


def csv(value: str | None, name: str = "") -> tuple[str, ...]:
    """Comma-separated names (the API's list convention: `datasets=a,b`). With `name`, a
    parameter that is given but names nothing is a 422, since an empty list would otherwise
    silently mean "all"."""
    names = tuple(v.strip() for v in value.split(",") if v.strip()) if value else ()
    if name and value is not None and not names:
        raise Unprocessable(f"{name} lists no name (got {value!r}); leave it out for all")
    return names


def aware(t: dt.datetime | None) -> dt.datetime | None:
    """A timestamp without a zone is UTC."""
    if t is not None and t.tzinfo is None:
        return t.replace(tzinfo=dt.UTC)
    return t

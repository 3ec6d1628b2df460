"""Request parsing shared by every domain's routes: query lists and times, and the NUL check
of JSON bodies."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, model_validator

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


def no_nul(value: Any, where: str = "the body") -> Any:
    """`value` unchanged, or a ValueError when a string anywhere in it holds a NUL character:
    PostgreSQL refuses NUL in text, so one must be a 422, never a 500."""
    if isinstance(value, str):
        if "\x00" in value:
            raise ValueError(f"{where} holds a NUL character")
    elif isinstance(value, dict):
        for k, v in value.items():
            no_nul(k, where)
            no_nul(v, where)
    elif isinstance(value, list | tuple):
        for v in value:
            no_nul(v, where)
    return value


class TextIn(BaseModel):
    """A request body whose strings are checked for NUL characters (`no_nul`)."""

    @model_validator(mode="before")
    @classmethod
    def _no_nul(cls, data: Any) -> Any:
        return no_nul(data)

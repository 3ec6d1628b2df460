"""Request and response shapes of key administration."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class KeyIn(BaseModel):
    role: Literal["robot", "trainer", "curator", "admin"]
    name: str = Field("", max_length=200)


class KeyOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)  # KeyOut.model_validate(row)

    id: str
    name: str
    role: str
    created_at: dt.datetime
    revoked_at: dt.datetime | None


class NewKeyOut(KeyOut):
    key: str = Field(description="shown once; only its hash is stored")


class WhoAmIOut(BaseModel):
    id: str
    name: str
    role: str
    permissions: list[str]

"""Request and response shapes of key administration."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import BaseModel, Field

from service.db.models import ApiKey


class KeyIn(BaseModel):
    role: Literal["robot", "trainer", "curator", "admin"]
    name: str = Field("", max_length=200)


class KeyOut(BaseModel):
    id: str
    name: str
    role: str
    created_at: dt.datetime
    revoked_at: dt.datetime | None

    @classmethod
    def of(cls, k: ApiKey) -> KeyOut:
        return cls(
            id=k.id, name=k.name, role=k.role, created_at=k.created_at, revoked_at=k.revoked_at
        )


class NewKeyOut(KeyOut):
    key: str = Field(description="shown once; only its hash is stored")


class WhoAmIOut(BaseModel):
    id: str
    name: str
    role: str
    permissions: list[str]

"""Key administration over HTTP (admin only); `winnow keys` does the same from a shell."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel, Field

from service.api.deps import Admin, Authenticated, RuntimeDep
from service.auth import keys, repository
from service.db.engine import transaction
from service.db.models import ApiKey
from service.errors import NotFound

router = APIRouter(prefix="/keys", tags=["keys"])
whoami_router = APIRouter(tags=["keys"])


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


@router.post("", response_model=NewKeyOut, status_code=201)
def create_key(rt: RuntimeDep, _: Admin, body: KeyIn) -> NewKeyOut:
    with transaction(rt.factory) as s:
        row, token = repository.create(s, body.role, body.name)
        return NewKeyOut(**KeyOut.of(row).model_dump(), key=token)


@router.get("", response_model=list[KeyOut])
def list_keys(rt: RuntimeDep, _: Admin) -> list[KeyOut]:
    with transaction(rt.factory) as s:
        return [KeyOut.of(k) for k in repository.list_keys(s)]


@router.delete("/{key_id}", response_model=KeyOut)
def revoke_key(rt: RuntimeDep, _: Admin, key_id: str) -> KeyOut:
    with transaction(rt.factory) as s:
        row = repository.revoke(s, key_id)
        if row is None:
            raise NotFound(f"no key {key_id!r}")
        return KeyOut.of(row)


class WhoAmIOut(BaseModel):
    id: str
    name: str
    role: str
    permissions: list[str]


@whoami_router.get("/whoami", response_model=WhoAmIOut, summary="The key making this request")
def whoami(key: Authenticated) -> WhoAmIOut:
    """Any valid key may ask; the UI uses it to check a key and show only what its role allows."""
    return WhoAmIOut(
        id=key.id, name=key.name, role=key.role, permissions=sorted(keys.ROLES[key.role])
    )

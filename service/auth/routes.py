"""Key administration over HTTP (admin only); `winnow keys` does the same from a shell."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import Admin, Authenticated, RuntimeDep
from service.auth import keys, service
from service.auth.schemas import KeyIn, KeyOut, NewKeyOut, WhoAmIOut

router = APIRouter(prefix="/keys", tags=["keys"])
whoami_router = APIRouter(tags=["keys"])


@router.post("", response_model=NewKeyOut, status_code=201)
def create_key(rt: RuntimeDep, _: Admin, body: KeyIn) -> NewKeyOut:
    return service.create(rt, body.role, body.name)


@router.get("", response_model=list[KeyOut])
def list_keys(rt: RuntimeDep, _: Admin) -> list[KeyOut]:
    return service.list_keys(rt)


@router.delete("/{key_id}", response_model=KeyOut)
def revoke_key(rt: RuntimeDep, _: Admin, key_id: str) -> KeyOut:
    return service.revoke(rt, key_id)


@whoami_router.get("/whoami", response_model=WhoAmIOut, summary="The key making this request")
def whoami(key: Authenticated) -> WhoAmIOut:
    """Any valid key may ask; the UI uses it to check a key and show only what its role allows."""
    return WhoAmIOut(
        id=key.id, name=key.name, role=key.role, permissions=sorted(keys.ROLES[key.role])
    )

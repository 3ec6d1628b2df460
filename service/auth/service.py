"""Key administration: create, list, revoke (the HTTP routes and `winnow keys` both)."""

from __future__ import annotations

from service.auth import repository
from service.auth.schemas import KeyOut, NewKeyOut
from service.db.engine import reading, transaction
from service.errors import NotFound
from service.runtime import Runtime


def create(rt: Runtime, role: str, name: str) -> NewKeyOut:
    with transaction(rt.factory) as s:
        row, token = repository.create(s, role, name)
        return NewKeyOut(**KeyOut.model_validate(row).model_dump(), key=token)


def list_keys(rt: Runtime) -> list[KeyOut]:
    with reading(rt.factory) as s:
        return [KeyOut.model_validate(k) for k in repository.list_keys(s)]


def revoke(rt: Runtime, key_id: str) -> KeyOut:
    with transaction(rt.factory) as s:
        row = repository.revoke(s, key_id)
        if row is None:
            raise NotFound(f"no key {key_id!r}")
        return KeyOut.model_validate(row)

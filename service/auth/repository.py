"""API-key rows: create, list, revoke, and look up the key behind a bearer token."""

from __future__ import annotations

from collections.abc import Collection

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.auth import keys
from service.db.models import ApiKey
from service.db.types import utcnow


def create(session: Session, role: str, name: str = "") -> tuple[ApiKey, str]:
    if role not in keys.ROLES:
        raise ValueError(f"unknown role {role!r}; roles: {', '.join(keys.ROLES)}")
    token, parsed = keys.generate()
    row = ApiKey(id=parsed.id, name=name, role=role, secret_hash=keys.hash_secret(parsed.secret))
    session.add(row)
    session.flush()
    return row, token


def ensure_bootstrap(session: Session, token: str) -> ApiKey:
    parsed = keys.bootstrap_id(token)
    row = session.get(ApiKey, parsed.id)
    if row is None:
        row = ApiKey(
            id=parsed.id,
            name="bootstrap",
            role="admin",
            secret_hash=keys.hash_secret(parsed.secret),
        )
        session.add(row)
        session.flush()
    return row


def authenticate(session: Session, token: str) -> ApiKey | None:
    parsed = keys.parse(token) or keys.bootstrap_id(token)
    row = session.get(ApiKey, parsed.id)
    if row is None or row.revoked_at is not None:
        # Compare anyway, so a wrong id costs the same time as a wrong secret.
        keys.matches(parsed.secret, "0" * 64)
        return None
    return row if keys.matches(parsed.secret, row.secret_hash) else None


def list_keys(session: Session) -> list[ApiKey]:
    return list(session.scalars(select(ApiKey).order_by(ApiKey.created_at, ApiKey.id)))


def revoke(session: Session, key_id: str) -> ApiKey | None:
    row = session.get(ApiKey, key_id)
    if row is not None and row.revoked_at is None:
        row.revoked_at = utcnow()
    return row


def has_admin(session: Session) -> bool:
    return (
        session.scalar(
            select(ApiKey.id).where(ApiKey.role == "admin", ApiKey.revoked_at.is_(None)).limit(1)
        )
        is not None
    )


def names_of(session: Session, key_ids: Collection[str]) -> dict[str, str]:
    """Key id -> name, for showing who did something (reviews, edits)."""
    if not key_ids:
        return {}
    rows = session.execute(select(ApiKey.id, ApiKey.name).where(ApiKey.id.in_(sorted(key_ids))))
    return {kid: name for kid, name in rows}

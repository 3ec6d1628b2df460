"""Pure key handling: roles and their permissions, key generation, parsing and hashing."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass

ROLES: dict[str, frozenset[str]] = {
    "robot": frozenset({"upload"}),
    "trainer": frozenset({"read"}),
    "curator": frozenset({"read", "review"}),
    "admin": frozenset({"upload", "read", "review", "admin"}),
}
PREFIX = "wn"


@dataclass(frozen=True)
class ParsedKey:
    id: str
    secret: str


def allows(role: str, permission: str) -> bool:
    return permission in ROLES.get(role, frozenset())


def roles_with(permission: str) -> list[str]:
    return [r for r, perms in ROLES.items() if permission in perms]


def generate() -> tuple[str, ParsedKey]:
    parsed = ParsedKey(secrets.token_hex(8), secrets.token_urlsafe(32))
    return f"{PREFIX}_{parsed.id}_{parsed.secret}", parsed


def parse(token: str) -> ParsedKey | None:
    prefix, _, rest = token.partition("_")
    key_id, _, secret = rest.partition("_")
    if prefix != PREFIX or len(key_id) != 16 or not secret:
        return None
    return ParsedKey(key_id, secret)


def bootstrap_id(token: str) -> ParsedKey:
    """A bootstrap key may be any string: derive a stable id from it so restarts reuse the row."""
    parsed = parse(token)
    if parsed is not None:
        return parsed
    return ParsedKey(hashlib.sha256(b"bootstrap:" + token.encode()).hexdigest()[:16], token)


def hash_secret(secret: str) -> str:
    # Keys are 256-bit random, so a plain sha256 is not brute-forceable; no slow KDF needed.
    return hashlib.sha256(secret.encode()).hexdigest()


def matches(secret: str, stored_hash: str) -> bool:
    return hmac.compare_digest(hash_secret(secret), stored_hash)

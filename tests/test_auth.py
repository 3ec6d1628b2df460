"""Every endpoint but /health needs a key of the right role: 401 without, 403 with the wrong."""

from __future__ import annotations

import pytest

from service.auth import keys
from tests.conftest import Live
from tests.factory import episode_bytes

ENDPOINTS = [
    ("POST", "/episodes", "upload"),
    ("GET", "/episodes", "read"),
    ("GET", "/episodes/x", "read"),
    ("GET", "/episodes/x/mcap", "read"),
    ("GET", "/metrics", "read"),
    ("GET", "/datasets/d/config", "read"),
    ("PUT", "/datasets/d/config", "admin"),
    ("GET", "/keys", "admin"),
    ("POST", "/keys", "admin"),
    ("DELETE", "/keys/x", "admin"),
    ("POST", "/episodes/x/review", "review"),
    ("GET", "/episodes/x/reviews", "read"),
    ("GET", "/datasets", "read"),
    ("GET", "/datasets/d/report", "read"),
    ("PUT", "/datasets/d/policy", "admin"),
    ("POST", "/datasets/d/rescore", "admin"),
    ("GET", "/mix", "read"),
    ("GET", "/mix/weights", "read"),
    ("POST", "/mixes", "read"),
    ("GET", "/mixes/x", "read"),
]


@pytest.mark.parametrize(("method", "path", "permission"), ENDPOINTS)
def test_missing_invalid_and_wrong_role(
    live: Live, method: str, path: str, permission: str
) -> None:
    body = episode_bytes(5) if path == "/episodes" and method == "POST" else None
    with live.client(None) as anon:
        r = anon.request(method, path, content=body)
        assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
        assert r.headers["www-authenticate"] == "Bearer"
    with live.client("wn_0123456789abcdef_not-a-real-secret") as forged:
        assert forged.request(method, path, content=body).status_code == 401
    for role in keys.ROLES:
        with live.client(live.key(role)) as c:
            r = c.request(method, path, content=body)
            if keys.allows(role, permission):
                assert r.status_code not in (401, 403), (role, r.text)
            else:
                assert r.status_code == 403 and r.json()["error"]["code"] == "forbidden", role


def test_roles_match_the_design() -> None:
    assert keys.allows("robot", "upload") and not keys.allows("robot", "read")
    assert keys.allows("trainer", "read") and not keys.allows("trainer", "upload")
    assert keys.allows("curator", "review") and not keys.allows("curator", "admin")
    assert all(keys.allows("admin", p) for p in ("upload", "read", "review", "admin"))


def test_keys_are_hashed_and_revocable(live: Live) -> None:
    with live.client() as admin:
        created = admin.post("/keys", json={"role": "trainer", "name": "cluster"})
        assert created.status_code == 201
        token, key_id = created.json()["key"], created.json()["id"]
        listed = admin.get("/keys").json()
        assert all("key" not in k and "secret_hash" not in k for k in listed)
        with live.client(token) as trainer:
            assert trainer.get("/episodes").status_code == 200
            assert admin.delete(f"/keys/{key_id}").json()["revoked_at"] is not None
            assert trainer.get("/episodes").status_code == 401
        assert admin.post("/keys", json={"role": "root"}).status_code == 422
    from service.db.engine import transaction
    from service.db.models import ApiKey

    with transaction(live.runtime.factory) as s:
        row = s.get(ApiKey, key_id)
        secret = token.split("_", 2)[2]  # the secret itself may contain "_"
        assert row is not None and secret and secret not in row.secret_hash


def test_bootstrap_key_is_idempotent(live: Live) -> None:
    from service.app import prepare

    prepare(live.runtime)
    prepare(live.runtime)
    with live.client() as admin:
        boot = [k for k in admin.get("/keys").json() if k["name"] == "bootstrap"]
        assert len(boot) == 1 and boot[0]["role"] == "admin"

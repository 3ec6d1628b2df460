"""Who may call what: every endpoint × every role, rate limits, body limits, CORS, secrets in
logs, and a full disk on the blob store."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from service.app import create_app
from service.config import Settings
from tests.conftest import ADMIN_KEY, Live, running
from tests.factory import episode_bytes

SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)

# The design, stated once: what each operation needs. A new endpoint fails the coverage check
# below until it is added here.
NEEDS: dict[tuple[str, str], str] = {
    ("GET", "/health"): "public",
    ("GET", "/metrics"): "read",
    ("POST", "/episodes"): "upload",
    ("POST", "/episodes/known"): "upload|read",
    ("POST", "/episodes/batch"): "upload",
    ("GET", "/episodes"): "read",
    ("GET", "/episodes/{episode_id}"): "read",
    ("GET", "/episodes/{episode_id}/series"): "read",
    ("GET", "/episodes/{episode_id}/inspect"): "read",
    ("GET", "/episodes/{episode_id}/mcap"): "read",
    ("PATCH", "/episodes/{episode_id}"): "review",
    ("DELETE", "/episodes/{episode_id}"): "admin",
    ("GET", "/episodes/{episode_id}/edits"): "read",
    ("POST", "/episodes/bulk"): "review",
    ("POST", "/episodes/bulk-review"): "review",
    ("POST", "/uploads"): "upload",
    ("HEAD", "/uploads/{upload_id}"): "upload",
    ("DELETE", "/uploads/{upload_id}"): "upload",
    ("PATCH", "/uploads/{upload_id}"): "upload",
    ("POST", "/episodes/{episode_id}/review"): "review",
    ("GET", "/episodes/{episode_id}/reviews"): "read",
    ("GET", "/flags/summary"): "read",
    ("GET", "/flags/reasons"): "read",
    ("GET", "/datasets/{name}/worst"): "read",
    ("POST", "/datasets/{name}/worst"): "review",
    ("POST", "/datasets/{name}/spot-checks"): "review",
    ("GET", "/datasets/{name}/spot-checks"): "read",
    ("GET", "/spot-checks/{check_id}"): "read",
    ("GET", "/datasets"): "read",
    ("GET", "/datasets/compare"): "read",
    ("GET", "/datasets/{name}/report"): "read",
    ("GET", "/datasets/{name}/normalization"): "read",
    ("GET", "/datasets/{name}/config"): "read",
    ("PUT", "/datasets/{name}/config"): "admin",
    ("GET", "/datasets/{name}/policy"): "read",
    ("PUT", "/datasets/{name}/policy"): "admin",
    ("POST", "/datasets/{name}/rescore"): "admin",
    ("GET", "/mix"): "read",
    ("GET", "/mix/weights"): "read",
    ("POST", "/mixes"): "read",
    ("GET", "/mixes/{mix_id}"): "read",
    ("GET", "/mixes/{mix_id}/changes"): "read",
    ("GET", "/weight-sets"): "read",
    ("PUT", "/weight-sets/{name}"): "review",
    ("GET", "/weight-sets/{name}"): "read",
    ("GET", "/weight-sets/{name}/versions"): "read",
    ("POST", "/weight-sets/{name}/learn"): "review",
    ("GET", "/weight-sets/{name}/learn/{job_id}"): "read",
    ("GET", "/episodes/{episode_id}/frames"): "read",
    ("GET", "/mixes/{mix_id}/overlap"): "read",
    ("POST", "/mixes/{mix_id}/exports"): "read",
    ("GET", "/mixes/{mix_id}/exports"): "read",
    ("GET", "/exports/{export_id}"): "read",
    ("GET", "/exports/{export_id}/archive"): "read",
    ("GET", "/events"): "read",
    ("GET", "/keys"): "admin",
    ("POST", "/keys"): "admin",
    ("DELETE", "/keys/{key_id}"): "admin",
    ("GET", "/whoami"): "any",
}
GRANTS = {
    "robot": {"upload"},
    "trainer": {"read"},
    "curator": {"read", "review"},
    "admin": {"upload", "read", "review", "admin"},
}
PLACEHOLDERS = {
    "episode_id": "0" * 32,
    "upload_id": "0" * 32,
    "name": "nope",
    "check_id": "999999",
    "mix_id": "mix_nope",
    "export_id": "0" * 64,
    "key_id": "0" * 16,
    "job_id": "999999",
}


def test_the_table_covers_every_documented_operation(tmp_path: Path) -> None:
    schema = create_app(Settings(data_dir=tmp_path)).openapi()
    documented = {(m.upper(), p) for p, ops in schema["paths"].items() for m in ops}
    assert documented == set(NEEDS)


@SQLITE
def test_every_endpoint_by_every_role(live: Live) -> None:
    keys = {role: live.key(role) for role in GRANTS}
    keys["admin"] = ADMIN_KEY
    for (method, template), need in NEEDS.items():
        path = template.format(**PLACEHOLDERS)
        params = {"a": "x", "b": "y"} if path == "/datasets/compare" else {}
        if path.endswith("/overlap"):
            params = {"with": "mix_nope"}
        if path == "/events":
            params = {"since": "0"}
        for role in (None, *GRANTS):
            headers = {"Tus-Resumable": "1.0.0"}
            if role is not None:
                headers["Authorization"] = f"Bearer {keys[role]}"
            with httpx.Client(base_url=live.url, headers=headers, timeout=30) as c:
                if path == "/events" and role is not None and "read" in GRANTS[role]:
                    with c.stream(method, path, params=params) as r:
                        status = r.status_code  # an endless stream: the status is enough
                else:
                    status = c.request(method, path, params=params).status_code
            where = f"{method} {template} as {role or 'anonymous'}"
            if need == "public":
                assert status not in (401, 403), where
            elif role is None:
                assert status == 401, where
            elif need == "any" or set(need.split("|")) & GRANTS[role]:
                assert status not in (401, 403), f"{where}: {status}"
            else:
                assert status == 403, f"{where}: {status}"


@SQLITE
def test_revoked_and_malformed_keys_are_refused(live: Live, api: httpx.Client) -> None:
    created = api.post("/keys", json={"role": "robot", "name": "leaky"}).json()
    assert created["key"].startswith("wn_")
    assert "key" not in api.get("/keys").json()[-1]  # shown once
    robot = live.client(created["key"])
    assert robot.get("/whoami").status_code == 200
    api.delete(f"/keys/{created['id']}")
    assert robot.get("/whoami").status_code == 401
    for bad in ("wn_", "wn_zz_zz", "Basic abc", created["key"] + "x", "x" * 5000):
        r = httpx.get(f"{live.url}/whoami", headers={"Authorization": f"Bearer {bad}"})
        assert r.status_code == 401, bad


@SQLITE
def test_rate_limits_answer_429_with_retry_after(live: Live, settings: Settings) -> None:
    app = create_app(
        settings.model_copy(update={"rate_limit_per_second": 1.0, "rate_limit_burst": 3})
    )
    limiter = app.state.limiter
    assert [limiter.take("k") for _ in range(3)] == [None, None, None]
    wait = limiter.take("k")
    assert wait is not None and 0 < wait <= 1.0
    assert limiter.take("other") is None  # per key
    # Over HTTP, on the live server: a trainer key runs dry, the admin key never does.
    live_limiter = live.app.state.limiter
    live_limiter.per_second, live_limiter.burst = 0.5, 2
    try:
        trainer = live.client(live.key("trainer"))
        codes = [trainer.get("/datasets").status_code for _ in range(4)]
        assert codes[:2] == [200, 200] and codes[-1] == 429
        r = trainer.get("/datasets")
        assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1
        assert r.json()["error"]["code"] == "rate_limited"
        with live.client() as admin:
            assert all(admin.get("/datasets").status_code == 200 for _ in range(10))
    finally:
        live_limiter.per_second, live_limiter.burst = settings.rate_limit_per_second, 200


@SQLITE
def test_large_json_bodies_are_refused_before_any_handler(live: Live, api: httpx.Client) -> None:
    huge = {"verdict": "keep", "note": "x" * (live.settings.max_json_bytes + 10)}
    r = api.post("/episodes/nope/review", json=huge)
    assert r.status_code == 413 and r.json()["error"]["code"] == "payload_too_large"

    def chunks() -> Iterator[bytes]:
        for _ in range(2000):
            yield b" " * 1024  # chunked, no Content-Length: counted as it arrives

    r = api.put(
        "/datasets/x/policy", content=chunks(), headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 413
    # Uploads stream and have their own limit.
    up = api.post(
        "/episodes", content=episode_bytes(30), headers={"Content-Type": "application/octet-stream"}
    )
    assert up.status_code == 202


@SQLITE
def test_cors_is_closed_by_default(live: Live) -> None:
    r = httpx.options(
        f"{live.url}/datasets",
        headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "GET"},
    )
    assert "access-control-allow-origin" not in r.headers
    r = httpx.get(f"{live.url}/health", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in r.headers


def test_cors_opens_only_to_configured_origins(tmp_path: Path) -> None:
    app = create_app(
        Settings(
            data_dir=tmp_path, cors_origins="https://lab.example", bootstrap_admin_key=ADMIN_KEY
        )
    )
    with running(app) as url, httpx.Client(base_url=url) as c:
        ok = c.get("/health", headers={"Origin": "https://lab.example"})
        assert ok.headers["access-control-allow-origin"] == "https://lab.example"
        other = c.get("/health", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers


@SQLITE
def test_no_secret_reaches_the_logs(live: Live, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    token = live.key("curator")
    with live.client(token) as c:
        c.get("/datasets")
        c.get("/whoami")
        c.get("/episodes/nope")
    with live.client("wn_0123456789abcdef_wrongsecret") as bad:
        bad.get("/datasets")
    text = caplog.text
    assert token not in text and token.split("_", 2)[2] not in text
    assert ADMIN_KEY not in text and "wrongsecret" not in text


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    mnt = tmp_path / f"full-{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount tmpfs: {done.stderr.decode().strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_blob_store_answers_507_and_keeps_nothing(tiny_disk: Path, tmp_path: Path) -> None:
    settings = Settings(
        data_dir=tmp_path / "data",
        blob_url=f"file://{tiny_disk}",
        bootstrap_admin_key=ADMIN_KEY,
        workers=0,
    )
    small = episode_bytes(40)
    big = episode_bytes(40_000, compression="none")  # ~6 MB: more than the disk holds
    headers = {"Authorization": f"Bearer {ADMIN_KEY}", "Content-Type": "application/octet-stream"}
    with running(create_app(settings)) as url, httpx.Client(base_url=url, timeout=60) as c:
        assert c.post("/episodes", content=small, headers=headers).status_code == 202
        r = c.post("/episodes", content=big, headers=headers)
        assert r.status_code == 507 and r.json()["error"]["code"] == "insufficient_storage"
        episodes = c.get("/episodes", headers=headers).json()["items"]
        assert len(episodes) == 1
        assert c.get(f"/episodes/{episodes[0]['id']}/mcap", headers=headers).content == small
    staged = list((tiny_disk / ".staging").iterdir())
    assert staged == []  # the half-written upload is gone

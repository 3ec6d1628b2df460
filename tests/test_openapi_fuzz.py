"""Schemathesis against the service's own OpenAPI schema: generated requests for every
operation (bounded), checking that none gets a 5xx and every response matches the schema."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.specs.openapi import checks as openapi_checks

from service.config import Settings
from tests.conftest import ADMIN_KEY, running
from tests.factory import episode_bytes

# The SSE stream never ends, and a mix may ask for 10 million entries by design; both have
# their own tests. Everything else is fuzzed.
SKIP = {("GET", "/events"), ("GET", "/mix"), ("POST", "/mixes")}
EXAMPLES = 12


@schemathesis.serializer("application/offset+octet-stream", "application/x-tar")
def _raw_bytes(ctx: Any, value: Any) -> bytes:
    """tus PATCH bodies and batch archives are raw bytes, like application/octet-stream."""
    if isinstance(value, bytes):
        return value
    return str(value).encode()


CHECKS = [
    schemathesis.checks.not_a_server_error,
    openapi_checks.status_code_conformance,
    openapi_checks.content_type_conformance,
    openapi_checks.response_schema_conformance,
]


@pytest.fixture(scope="module")
def fuzz_target(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Any]]:
    from service.app import create_app

    data = tmp_path_factory.mktemp("fuzz") / "data"
    app = create_app(
        Settings(data_dir=data, bootstrap_admin_key=ADMIN_KEY, workers=0, rate_limit_per_second=0)
    )
    with running(app) as url:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {ADMIN_KEY}"}) as c:
            for i in range(3):
                c.post(
                    "/episodes",
                    content=episode_bytes(40, seed=i),
                    headers={"Content-Type": "application/octet-stream"},
                )
        yield url, app


def test_generated_requests_get_no_5xx_and_match_the_schema(
    fuzz_target: tuple[str, Any],
) -> None:
    url, _app = fuzz_target
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    failures: list[str] = []
    tried = 0
    calls = 0
    for result in schema.get_all_operations():
        op = result.ok()  # type: ignore[union-attr]  # an unparseable operation fails here
        if (op.method.upper(), op.path) in SKIP:
            continue
        tried += 1

        @given(case=op.as_strategy())
        @settings(
            max_examples=EXAMPLES,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def run(case: Any) -> None:
            nonlocal calls
            calls += 1
            headers = dict(case.headers or {})
            headers.setdefault("Authorization", f"Bearer {ADMIN_KEY}")
            case.call_and_validate(base_url=url, headers=headers, checks=CHECKS)

        try:
            run()
        except Exception as exc:  # one report for all operations, not just the first
            failures.append(f"{op.method.upper()} {op.path}: {str(exc)[:1500]}")
    assert tried >= 30 and calls >= 5 * tried, (tried, calls)
    assert failures == [], "\n\n".join(failures)

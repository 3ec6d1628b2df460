"""FastAPI dependencies: the runtime, and API-key authentication with role checks."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.api.limits import RateLimiter, retry_after
from service.auth import keys, repository
from service.datasets.statistics import Judge
from service.db.engine import reading
from service.db.models import ApiKey, Episode
from service.errors import Forbidden, TooManyRequests, Unauthorized
from service.mixing.eligibility import judge_with
from service.observability.metrics import ApiMetrics
from service.runtime import Runtime

_bearer = HTTPBearer(auto_error=False, description="An API key: `Authorization: Bearer wn_...`")


# Dependencies that do no I/O are `async def`: FastAPI runs a plain `def` dependency in a
# worker thread, and each such trip cost ~0.2 ms of CPU per request on a 2-core machine.
async def runtime(request: Request) -> Runtime:
    rt: Runtime = request.app.state.runtime
    return rt


async def metrics(request: Request) -> ApiMetrics:
    m: ApiMetrics = request.app.state.metrics
    return m


async def judge(request: Request) -> Judge:
    """Relative judgements from this process's mixing index once it is loaded, else from the
    database: a flagged page at 10^7 episodes reads no dataset whole."""
    return judge_with(getattr(request.app.state, "mix_index", None))


RuntimeDep = Annotated[Runtime, Depends(runtime)]
MetricsDep = Annotated[ApiMetrics, Depends(metrics)]
JudgeDep = Annotated[Judge, Depends(judge)]


def require(permission: str) -> Callable[..., ApiKey]:
    def check(
        request: Request,
        rt: RuntimeDep,
        creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    ) -> ApiKey:
        challenge = {"WWW-Authenticate": "Bearer"}
        if creds is None or not creds.credentials:
            raise Unauthorized(
                "missing API key: send 'Authorization: Bearer <key>'", headers=challenge
            )
        with reading(rt.factory) as s:
            key = repository.authenticate(s, creds.credentials)
        if key is None:
            raise Unauthorized("invalid or revoked API key", headers=challenge)
        if permission and not keys.allows(key.role, permission):
            raise Forbidden(
                f"a {key.role} key cannot {permission}; roles that can: "
                f"{', '.join(keys.roles_with(permission))}"
            )
        if key.role != "admin":
            limiter: RateLimiter = request.app.state.limiter
            wait = limiter.take(key.id)
            if wait is not None:
                raise TooManyRequests(
                    f"key {key.id} is over {limiter.per_second:g} requests/s; retry later",
                    headers={"Retry-After": retry_after(wait)},
                )
        return key

    return check


# Any valid key, whatever its role.
Authenticated = Annotated[ApiKey, Depends(require(""))]
Uploader = Annotated[ApiKey, Depends(require("upload"))]
Reader = Annotated[ApiKey, Depends(require("read"))]
Reviewer = Annotated[ApiKey, Depends(require("review"))]
Admin = Annotated[ApiKey, Depends(require("admin"))]


def load_episode(rt: RuntimeDep, episode_id: str) -> Episode:
    """The episode the path names, or a 404: for routes that need only its row."""
    from service.episodes.service import get

    return get(rt, episode_id)


EpisodeDep = Annotated[Episode, Depends(load_episode)]

"""`/health` (no auth: load balancers call it) and `/metrics` (Prometheus)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from service import __version__
from service.api.deps import MetricsDep, Reader, RuntimeDep

router = APIRouter(tags=["system"])


@router.get("/health", summary="200 when the database and blob store answer")
def health(rt: RuntimeDep) -> JSONResponse:
    checks = rt.checks()
    ok = all(v == "ok" for v in checks.values())
    return JSONResponse(
        {"status": "ok" if ok else "unavailable", "version": __version__, "checks": checks},
        status_code=200 if ok else 503,
    )


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
def metrics(m: MetricsDep, _: Reader) -> Response:
    return Response(m.render(), media_type="text/plain; version=0.0.4; charset=utf-8")

"""The FastAPI application factory. Building the app does no I/O; the lifespan opens resources."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi_offline import FastAPIOffline

from service import __version__
from service.api.safejson import SafeJSONResponse
from service.config import Settings
from service.errors import install_handlers
from service.runtime import Runtime

log = logging.getLogger("winnow.app")

DESCRIPTION = """
Winnow ingests robot episodes as MCAP files, scores their quality in background workers and
serves curated, reproducible training mixes.

Authenticate with `Authorization: Bearer <API key>`. Errors are JSON:
`{"error": {"code": "...", "message": "...", "detail": ...}}`.
"""


def prepare(rt: Runtime) -> None:
    """Migrate, register the bootstrap key, sweep uploads a crash left half-written."""
    from service.auth import repository
    from service.db import migrate
    from service.db.engine import transaction

    migrate.upgrade(rt.engine)
    if rt.settings.bootstrap_admin_key:
        with transaction(rt.factory) as s:
            repository.ensure_bootstrap(s, rt.settings.bootstrap_admin_key)
    removed = rt.blobs.sweep_stale(older_than_s=24 * 3600)
    if removed:
        log.info("removed %d stale staged uploads", removed)
    from service.uploads.service import sweep

    expired = sweep(rt)
    if expired:
        log.info("removed %d expired or orphaned resumable uploads", expired)


def warm_up(database_url: str) -> None:
    """Import the heavy numeric modules now, not inside the first report request or the
    mixing index's first load."""
    import scipy.cluster.hierarchy
    import scipy.spatial.distance
    import scipy.stats  # noqa: F401

    if database_url.startswith("postgresql"):
        # The index's full load splits its columns with pyarrow (service/mixing/aggregate.py);
        # importing pyarrow.compute took 0.4 s of the first /mix on a fresh server.
        import pyarrow.compute  # noqa: F401


def create_app(settings: Settings, *, runtime: Runtime | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from service.mixing.cache import ResponseCache
        from service.mixing.index import EligibilityIndex
        from service.observability.metrics import ApiMetrics

        rt = runtime or Runtime.open(settings)
        prepare(rt)
        warm_up(rt.settings.database_url)
        app.state.runtime = rt
        app.state.metrics = ApiMetrics(rt.factory)
        app.state.mix_index = EligibilityIndex(save_dir=rt.settings.data_dir / "mix-index")
        app.state.mix_cache = ResponseCache()
        app.state.metrics.watch_mixing(app.state.mix_index, app.state.mix_cache)
        # Load the mixing index now rather than in the first trainer's request.
        preload = app.state.mix_index.preload(rt.factory)
        try:
            yield
        finally:
            preload.join(timeout=60)
            app.state.mix_index.save()  # the next start reads this and the changes since
            if runtime is None:
                rt.close()

    # Swagger UI and ReDoc assets served from the pinned fastapi-offline package, not a CDN:
    # /docs and /redoc work on a lab network with no internet.
    app = FastAPIOffline(
        redoc_url=None,  # service/api/docs.py serves it, without its one CDN image
        title="Winnow",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        default_response_class=SafeJSONResponse,
    )
    install_handlers(app)
    from service.api.limits import BodyLimit, RateLimiter, RejectNul

    app.state.limiter = RateLimiter(settings.rate_limit_per_second, settings.rate_limit_burst)
    app.add_middleware(BodyLimit, max_bytes=settings.max_json_bytes)
    app.add_middleware(RejectNul)
    origins = [o.strip() for o in settings.cors_origins.split(",") if o.strip()]
    if origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["*"],
            allow_headers=["*"],
            expose_headers=["Location", "Upload-Offset", "Upload-Length", "Tus-Resumable"],
        )
    from service.api.system import router as system
    from service.auth.routes import router as keys
    from service.auth.routes import whoami_router
    from service.curation.routes import router as curation
    from service.datasets.routes import router as datasets
    from service.episodes.routes import router as episodes
    from service.events.routes import router as events
    from service.exports.routes import router as exports
    from service.mixing.routes import router as mixing
    from service.ui import router as ui
    from service.uploads.routes import router as uploads
    from service.weightsets.routes import router as weightsets

    routers = (
        system,
        episodes,
        uploads,
        curation,
        datasets,
        mixing,
        weightsets,
        exports,
        events,
        keys,
        whoami_router,
    )
    from service.errors import ERROR_RESPONSES

    for router in routers:
        app.include_router(router, responses=ERROR_RESPONSES)
    app.include_router(ui)
    from service.api.docs import router as docs

    app.include_router(docs)
    return app

"""The process-wide resources a running service holds, built once from Settings and passed on."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker
from service.storage.blobs import BlobStore, open_blob_store


@dataclass
class Runtime:
    settings: Settings
    engine: Engine
    factory: sessionmaker[Session]
    blobs: BlobStore

    @classmethod
    def open(cls, settings: Settings) -> Runtime:
        engine = make_engine(
            settings.resolved_database_url,
            pool_size=settings.db_pool_size,
            max_overflow=settings.db_max_overflow,
        )
        blobs = open_blob_store(settings.resolved_blob_url, tmp_dir=settings.data_dir / "tmp")
        return cls(settings, engine, make_sessionmaker(engine), blobs)

    def checks(self) -> dict[str, str]:
        """ "ok" or the error, for the database and the blob store (`GET /health`)."""
        from service.db.engine import ping

        def database() -> None:
            ping(self.factory)

        probes: tuple[tuple[str, Callable[[], None]], ...] = (
            ("database", database),
            ("blobs", self.blobs.check),
        )
        out: dict[str, str] = {}
        for name, probe in probes:
            try:
                probe()
                out[name] = "ok"
            except Exception as exc:
                out[name] = f"error: {type(exc).__name__}: {exc}"
        return out

    def close(self) -> None:
        self.engine.dispose()

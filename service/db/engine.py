"""Engine and session construction, and the one place transactions are committed."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import Engine, create_engine, text
from sqlalchemy.orm import Session, sessionmaker

from service.db import sqlite


def make_engine(url: str, *, pool_size: int = 5, max_overflow: int = 10) -> Engine:
    if sqlite.is_sqlite(url):
        sqlite.prepare_path(url)
        engine = create_engine(url, connect_args={"timeout": sqlite.BUSY_TIMEOUT_MS / 1000})
        sqlite.configure(engine)
        return engine
    # Each API or worker process holds its own pool: size the database's max_connections for
    # processes × (pool_size + max_overflow).
    return create_engine(
        url, pool_pre_ping=True, pool_size=pool_size, max_overflow=max_overflow, pool_recycle=1800
    )


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def reading(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A read-only transaction: never takes SQLite's write lock.

    It ends with a commit (there is nothing to write) because a rollback would expire the
    loaded objects the caller goes on using.
    """
    session = factory()
    try:
        session.connection(execution_options={sqlite.READ_ONLY: True})
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def ping(factory: sessionmaker[Session]) -> None:
    """One round trip to the database; raises when it does not answer."""
    with reading(factory) as s:
        s.execute(text("SELECT 1"))


@contextmanager
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    """Commit on success, roll back on any error. Services only flush."""
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()

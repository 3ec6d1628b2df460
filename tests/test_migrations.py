"""Alembic is the only way the schema is made: upgrade from empty, downgrade, no drift."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Engine, inspect

from service.db import migrate
from service.db.engine import make_engine
from service.db.models import Base
from tests.postgres import Cluster


def test_upgrade_from_empty_matches_the_models_and_downgrades(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    try:
        assert migrate.current(engine) is None
        migrate.upgrade(engine)
        assert migrate.current(engine) == migrate.head()
        tables = set(inspect(engine).get_table_names())
        assert set(Base.metadata.tables) <= tables
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), Base.metadata)
        assert diff == [], f"models and migrations differ: {diff}"
        migrate.upgrade(engine)  # idempotent
        migrate.downgrade(engine, "base")
        assert set(inspect(engine).get_table_names()) <= {"alembic_version"}
    finally:
        engine.dispose()


def test_sqlite_pragmas(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'p.db'}")
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
            assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
    finally:
        engine.dispose()


@pytest.mark.parametrize("backend", ["sqlite", "postgresql"])
def test_replicas_starting_together_migrate_once(
    backend: str, tmp_path: Path, pg_cluster: Cluster | None
) -> None:
    if backend == "postgresql":
        if pg_cluster is None:
            pytest.skip("PostgreSQL is not installed")
        url = pg_cluster.new_database()
    else:
        url = f"sqlite:///{tmp_path / 'race.db'}"
    engines = [make_engine(url) for _ in range(4)]
    errors: list[BaseException] = []

    def start(engine: Engine) -> None:
        try:
            migrate.upgrade(engine)
        except BaseException as exc:  # collected: the test asserts there are none
            errors.append(exc)

    threads = [threading.Thread(target=start, args=(e,)) for e in engines]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert migrate.current(engines[0]) == migrate.head()
    for e in engines:
        e.dispose()


def test_length_jerk_and_duration_are_copied_onto_the_episodes(tmp_path: Path) -> None:
    """0022 and 0026: episodes scored before them carry their length, jerk and duration
    metrics on the row."""
    from sqlalchemy import text

    engine = make_engine(f"sqlite:///{tmp_path / 'm.db'}")
    try:
        migrate.upgrade(engine, "0021")
        with engine.begin() as conn:
            for eid in ("e1", "e2"):
                conn.execute(
                    text(
                        "INSERT INTO episodes (id, sha256, size_bytes, dataset, task, embodiment, "
                        "robot_id, extra, status, created_at, change_seq) VALUES (:id, :h, 1, "
                        "'d', '', '', '', '{}', 'scored', '2026-01-01 00:00:00', 0)"
                    ),
                    {"id": eid, "h": eid * 32},
                )
            metrics = (("length", 120.0), ("jerk_per_s3", 3.5), ("duration_s", 2.38))
            for name, value in (*metrics, ("quality", 0.9), ("obs_duration_s", 9.0)):
                conn.execute(
                    text(
                        "INSERT INTO episode_metrics (episode_id, name, value, scorer, "
                        "scorer_version, dataset) VALUES ('e1', :n, :v, 'core', '4', 'd')"
                    ),
                    {"n": name, "v": value},
                )
        migrate.upgrade(engine)
        with engine.connect() as conn:
            rows = conn.execute(
                text("SELECT id, length, jerk, duration FROM episodes ORDER BY id")
            ).all()
        assert [tuple(r) for r in rows] == [("e1", 120.0, 3.5, 2.38), ("e2", None, None, None)]
    finally:
        engine.dispose()

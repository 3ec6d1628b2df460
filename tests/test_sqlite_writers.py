"""SQLite writers take turns on the write lock with short waits, not SQLite's long sleeps."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest

from service.db import sqlite


def _connect(path: Path) -> sqlite3.Connection:
    conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    conn.execute(f"PRAGMA busy_timeout={sqlite.BUSY_TIMEOUT_MS}")
    conn.execute("PRAGMA journal_mode=WAL")
    return conn


@pytest.fixture
def writers(tmp_path: Path) -> tuple[sqlite3.Connection, sqlite3.Connection]:
    """Two connections to one database file, as two processes would hold."""
    db = tmp_path / "w.sqlite"
    return _connect(db), _connect(db)


def test_a_second_writer_goes_on_once_the_first_commits(
    writers: tuple[sqlite3.Connection, sqlite3.Connection], monkeypatch: pytest.MonkeyPatch
) -> None:
    first, second = writers
    first.execute("CREATE TABLE t (x)")
    first.execute("BEGIN IMMEDIATE")
    first.execute("INSERT INTO t VALUES (1)")
    waiting, released = threading.Event(), threading.Event()
    pauses: list[float] = []
    real_sleep = time.sleep

    def pause(seconds: float) -> None:  # the backoff between tries: the second one waits
        pauses.append(seconds)
        waiting.set()
        real_sleep(seconds)

    monkeypatch.setattr("service.db.sqlite.time.sleep", pause)
    saw_release: list[bool] = []

    def write() -> None:
        sqlite.begin_immediate(second)
        saw_release.append(released.is_set())
        second.execute("INSERT INTO t VALUES (2)")
        second.execute("COMMIT")

    thread = threading.Thread(target=write)
    thread.start()
    assert waiting.wait(10), "the second writer never found the lock taken"
    released.set()
    first.execute("COMMIT")
    thread.join(10)
    assert saw_release == [True]  # it began only after the first writer's commit
    assert [r[0] for r in first.execute("SELECT x FROM t ORDER BY x")] == [1, 2]
    assert max(pauses) <= sqlite._LONGEST_PAUSE_S  # no sleep of SQLite's 10-100 ms kind
    # The busy timeout is back for every other statement.
    assert second.execute("PRAGMA busy_timeout").fetchone()[0] == sqlite.BUSY_TIMEOUT_MS


def test_a_writer_gives_up_after_the_busy_timeout(
    writers: tuple[sqlite3.Connection, sqlite3.Connection], monkeypatch: pytest.MonkeyPatch
) -> None:
    first, second = writers
    first.execute("BEGIN IMMEDIATE")
    monkeypatch.setattr(sqlite, "BUSY_TIMEOUT_MS", 30)
    with pytest.raises(sqlite3.OperationalError, match="locked"):
        sqlite.begin_immediate(second)
    assert second.execute("PRAGMA busy_timeout").fetchone()[0] == 30
    assert not second.in_transaction
    first.execute("ROLLBACK")


def test_other_errors_are_not_retried(tmp_path: Path) -> None:
    conn = _connect(tmp_path / "w.sqlite")
    conn.execute("BEGIN")
    with pytest.raises(sqlite3.OperationalError, match="within a transaction"):
        sqlite.begin_immediate(conn)
    conn.execute("ROLLBACK")


def test_a_commit_waits_for_the_wal_on_disk(tmp_path: Path) -> None:
    """synchronous=FULL on every connection Winnow opens: an acknowledged upload's rows
    survive a power loss, not only a killed process (NORMAL loses the last commits there)."""
    from service.db.engine import make_engine

    engine = make_engine(f"sqlite:///{tmp_path / 'winnow.sqlite'}")
    try:
        with engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 2  # FULL
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    finally:
        engine.dispose()

"""Everything SQLite-specific lives here, so PostgreSQL needs no redesign.

WAL lets readers run beside the one writer; the busy timeout makes a second writer wait rather
than fail with "database is locked"; foreign keys are off by default in SQLite and must be
switched on per connection. `BEGIN IMMEDIATE` takes the write lock at the start of a write
transaction, so two writers queue instead of deadlocking on lock upgrade.
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, event
from sqlalchemy.engine import make_url

BUSY_TIMEOUT_MS = 30_000
READ_ONLY = "winnow_read_only"


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def prepare_path(url: str) -> None:
    database = make_url(url).database
    if database and database != ":memory:":
        Path(database).parent.mkdir(parents=True, exist_ok=True)


def _to_wal(cur: Any) -> None:
    """Switch a new database file to WAL (the mode then stays with the file). The switch needs
    the file to itself, and SQLite answers "database is locked" at once, without its busy
    handler, while another connection reads it: several processes opening a new database
    together (replicas starting at once) would fail. So try again, within the busy timeout."""
    deadline = time.monotonic() + BUSY_TIMEOUT_MS / 1000
    pause = 0.005
    while True:
        try:
            cur.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
        time.sleep(pause)  # a backoff between tries, not a wait for anything in particular
        pause = min(0.2, pause * 2)


def configure(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # Let SQLAlchemy, not the driver, decide where transactions begin.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")
        if cur.execute("PRAGMA journal_mode").fetchone()[0] != "wal":
            _to_wal(cur)
        cur.execute("PRAGMA foreign_keys=ON")
        # FULL: a commit returns once the WAL is on disk. NORMAL survives a killed process but
        # may lose the last commits to a power loss, and an upload's 2xx promises its rows
        # (the blob is flushed before them, service/storage/local.py). Workers' commits too,
        # though a lost result would be scored again: under NORMAL other connections see a
        # commit before it is on disk, so the mixing index could read changes that a power
        # loss then takes back, and their eligibility stamps would be issued again to other
        # changes (service/db/generation.py), which the index would then miss.
        cur.execute("PRAGMA synchronous=FULL")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        # Read-only transactions (see engine.reading) begin deferred: under WAL they never
        # wait for, or hold up, the one writer.
        if conn.get_execution_options().get(READ_ONLY):
            conn.exec_driver_sql("BEGIN")
        else:
            begin_immediate(conn.connection.dbapi_connection)


# Waits between tries for the write lock: short, so a writer goes on within ~1 ms of the lock
# coming free. SQLite's own busy handler sleeps 1, 2, 5, 10, 15, 20, 25 ms ... between tries:
# with an API and two workers writing, the API spent ~30 % of an upload run asleep in it
# (bench/ingest_rate.py), mostly after the lock was free again.
_FIRST_PAUSE_S, _LONGEST_PAUSE_S = 0.0001, 0.002


def begin_immediate(dbapi_conn: Any) -> None:
    """BEGIN IMMEDIATE, trying again at short intervals while another connection writes, for
    up to the busy timeout (which stays set for every other statement)."""
    deadline = time.monotonic() + BUSY_TIMEOUT_MS / 1000
    pause = _FIRST_PAUSE_S
    dbapi_conn.execute("PRAGMA busy_timeout=0")
    try:
        while True:
            try:
                dbapi_conn.execute("BEGIN IMMEDIATE")
                return
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) and "busy" not in str(exc):
                    raise
                if time.monotonic() > deadline:
                    raise
            time.sleep(pause)  # a backoff between tries for a lock another process holds
            pause = min(_LONGEST_PAUSE_S, pause * 1.5)
    finally:
        dbapi_conn.execute(f"PRAGMA busy_timeout={BUSY_TIMEOUT_MS}")

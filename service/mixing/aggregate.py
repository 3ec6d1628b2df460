"""The mixing index's full load on PostgreSQL as a few large values: each column of an id range
aggregated into one value (`string_agg`), several ranges read at once on their own connections.

COPY sends one message per row, and taking 10^6 of them apart in Python cost more than
PostgreSQL took to produce them. Aggregated, a range of 10^6 episodes arrives as 13 values:
numbers in their binary form (decoded by numpy), ids and hashes back to back, other text joined
by a separator (pyarrow splits it). Every aggregate of one query sees the rows in the same
order, so the columns stay aligned. The ranges are cut at quantiles of a page sample of ids;
each part stays far below PostgreSQL's 1 GB limit on one value, and the reader sorts the whole
by dataset and id afterwards. Flags come the same way: one value of ids per reason.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from sqlalchemy import Engine, QueuePool, text
from sqlalchemy.orm import Session

from service.mixing.arrow import NAMES

PART_ROWS = 1_000_000  # episodes per aggregated part: 64 MB of hashes, 13 values
SPLIT_FROM = 50_000  # below this, one part: the sample and the threads cost more than they save
SAMPLE_PER_PART = 200  # sampled ids per part boundary
THREADS = max(1, min(4, os.cpu_count() or 1))

# Two forms of the same columns, in NAMES' order (service/mixing/reads.py's query, operator ''
# when NULL). SAFE joins each text value's bytes with NUL, which PostgreSQL text never holds.
# FAST costs PostgreSQL less than half the CPU (4.5 -> 2 s a core at 10^6 episodes: converting
# every value to bytea was most of it): text joined as text, with \x01 between values and none
# between ids and hashes, and created_at in its own binary form. A value holding \x01, or an id
# or hash of another width, shows as a count that does not add up (each extra \x01 is one
# more part; varchar(32) ids total 32 bytes each only when all are 32 long), and that range is
# read again in SAFE form (see _fixed for ids).
_TEXT = "string_agg(convert_to(coalesce({0}, ''), 'UTF8'), '\\x00'::bytea)"
_FAST_TEXT = "convert_to(string_agg(coalesce({0}, ''), chr(1)), 'UTF8')"
_FIXED = "convert_to(string_agg({0}, ''), 'UTF8')"
_FLOAT = "string_agg(float8send(coalesce(CAST({0} AS float8), 'NaN'::float8)), ''::bytea)"
_OUTCOME = "string_agg(CASE WHEN success IS NULL THEN '2' WHEN success THEN '1' ELSE '0' END, '')"
_LABELS = ("task", "embodiment", "robot_id", "operator", "status")
_NUMBERS = tuple(_FLOAT.format(c) for c in ("length", "jerk", "cameras", "duration"))
SAFE = ", ".join(
    [
        "count(*)",
        *(_TEXT.format(c) for c in ("dataset", "id", "sha256", *_LABELS)),
        _OUTCOME,
        "string_agg(int8send(CAST(round(extract(epoch FROM created_at) * 1000000) AS bigint)),"
        " ''::bytea)",
        *_NUMBERS,
    ]
)
FAST = ", ".join(
    [
        "count(*)",
        _FAST_TEXT.format("dataset"),
        _FIXED.format("id"),
        _FIXED.format("sha256"),
        *(_FAST_TEXT.format(c) for c in _LABELS),
        _OUTCOME,
        "string_agg(timestamp_send(created_at), ''::bytea)",  # µs since 2000-01-01
        *_NUMBERS,
    ]
)
TEXT_COLUMNS = 8  # dataset .. status
_WIDTHS = {1: 32, 2: 64}  # FAST's fixed-width columns (id, sha256) by position
_Y2K_MICROS = 946_684_800_000_000  # PostgreSQL's timestamp epoch, in Unix microseconds


def batches(session: Session, threads: int = THREADS) -> Iterator[Any]:
    """Every episode's NAMES columns as pyarrow record batches, one per id range, in no
    particular order; at most `threads` ranges read at once (on connections the pool can
    spare) and one more waiting."""
    bind = session.get_bind()
    engine: Engine = bind if isinstance(bind, Engine) else bind.engine
    ranges = _ranges(session, threads)
    threads = min(threads, len(ranges), _spare(engine))
    if threads <= 1:  # on the session's own connection: a pool of one must not wait on itself
        raw = session.connection().connection.dbapi_connection
        for lo, hi in ranges:
            batch = _part(raw, lo, hi)
            if batch is not None:
                yield batch
        return
    with ThreadPoolExecutor(max_workers=threads) as pool:
        waiting: deque[Future[Any]] = deque()
        for lo, hi in ranges:
            waiting.append(pool.submit(_pooled_part, engine, lo, hi))
            if len(waiting) > threads:
                batch = waiting.popleft().result()
                if batch is not None:
                    yield batch
        while waiting:
            batch = waiting.popleft().result()
            if batch is not None:
                yield batch


def _spare(engine: Engine) -> int:
    """Connections the engine's pool can hand out now without waiting (WINNOW_DB_POOL_SIZE
    and WINNOW_DB_MAX_OVERFLOW may leave none beside the session's)."""
    pool = engine.pool
    if not isinstance(pool, QueuePool):
        return THREADS
    overflow = int(getattr(pool, "_max_overflow", 0))
    if overflow < 0:  # unbounded
        return THREADS
    return max(0, pool.size() + overflow - pool.checkedout())


def _ranges(session: Session, threads: int) -> list[tuple[str | None, str | None]]:
    """Id ranges [lo, hi) of about equal size (None: open), from a sample of the table."""
    estimate = session.scalar(
        text("SELECT CAST(reltuples AS bigint) FROM pg_class WHERE oid = 'episodes'::regclass")
    )
    n = int(estimate or 0)
    if n <= 0:  # never analysed
        n = int(session.scalar(text("SELECT count(*) FROM episodes")) or 0)
    if n < SPLIT_FROM:
        return [(None, None)]
    parts = max(threads, math.ceil(n / PART_ROWS))
    percent = min(100.0, 100.0 * SAMPLE_PER_PART * parts / n)
    sample = sorted(
        session.scalars(text(f"SELECT id FROM episodes TABLESAMPLE SYSTEM ({percent:.6f})"))
    )
    cuts = sorted({sample[len(sample) * k // parts] for k in range(1, parts)} if sample else ())
    return list(zip([None, *cuts], [*cuts, None], strict=True))


def _pooled_part(engine: Engine, lo: str | None, hi: str | None) -> Any:
    raw = engine.raw_connection()
    try:
        return _part(raw, lo, hi)
    finally:
        raw.close()  # back to the pool, its transaction rolled back


def _part(raw: Any, lo: str | None, hi: str | None) -> Any:
    where, params = [], []
    if lo is not None:
        where.append("id >= %s")
        params.append(lo)
    if hi is not None:
        where.append("id < %s")
        params.append(hi)
    rest = f" FROM episodes WHERE {' AND '.join(where)}" if where else " FROM episodes"
    row = _fetch(raw, "SELECT " + FAST + rest, params)
    if row is None or not row[0]:
        return None
    batch = _batch(int(row[0]), row[1:], fast=True)
    if batch is None:  # a value that breaks the fast form's split: this range again, safely
        row = _fetch(raw, "SELECT " + SAFE + rest, params)
        if row is None or not row[0]:
            return None
        batch = _batch(int(row[0]), row[1:], fast=False)
    if batch is None:
        raise RuntimeError("an aggregated text column did not split into one value per row")
    return batch


def _fixed(blob: bytes, n: int, width: int) -> bool:
    """Whether `blob` is n values of exactly `width` characters back to back: true when it is
    n * width bytes of ASCII, since no varchar(width) value is longer (a character of several
    bytes could make a long value and a short one add up)."""
    return len(blob) == n * width and (not blob or bool(np.frombuffer(blob, np.uint8).max() < 128))


def _fetch(raw: Any, sql: str, params: list[str]) -> Any:
    cur: Any = raw.cursor(binary=True)  # psycopg's: bytea as bytes, not hex text
    try:
        cur.execute(sql, params)
        return cur.fetchone()
    finally:
        cur.close()


def _batch(n: int, values: tuple[Any, ...], *, fast: bool) -> Any:
    """The record batch of one range's aggregated values; None when a text column does not
    come apart into n values (only the fast form can fail so)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arrays = []
    for i, blob in enumerate(values[:TEXT_COLUMNS]):
        width = _WIDTHS.get(i) if fast else None
        if width is not None:  # ids and hashes back to back, no separator
            if not _fixed(blob, n, width):
                return None
            buffers = [None, pa.py_buffer(blob)]
            arrays.append(pa.FixedSizeBinaryArray.from_buffers(pa.binary(width), n, buffers))
            continue
        joined = pa.array([bytes(blob)], type=pa.large_binary())
        parts = pc.split_pattern(joined, pattern=b"\x01" if fast else b"\x00").flatten()
        if len(parts) != n:
            return None
        arrays.append(parts.cast(pa.large_string()))
    outcome = np.frombuffer(values[TEXT_COLUMNS].encode("ascii"), dtype=np.uint8)
    arrays.append(pa.array(outcome == ord("1"), mask=outcome == ord("2")))
    created = np.frombuffer(values[TEXT_COLUMNS + 1], dtype=">i8").astype(np.int64)
    arrays.append(pa.array(created + _Y2K_MICROS if fast else created))
    for blob in values[TEXT_COLUMNS + 2 :]:
        arrays.append(pa.array(np.frombuffer(blob, dtype=">f8").astype(np.float64)))
    return pa.RecordBatch.from_arrays(arrays, names=list(NAMES))


def flagged(session: Session) -> list[tuple[str, Any]] | None:
    """Every flag as (reason, the ids of the episodes it is on, numpy S32), one aggregated value
    per reason; None when some id is not 32 long (the caller reads the rows instead)."""
    raw = session.connection().connection.dbapi_connection
    rows = _fetch_all(
        raw,
        "SELECT reason, count(*), " + _FIXED.format("episode_id") + " FROM episode_flags"
        " GROUP BY reason",
    )
    out = []
    for reason, n, blob in rows:
        if not _fixed(blob, n, 32):
            return None
        out.append((reason, np.frombuffer(blob, dtype="S32")))
    return out


def _fetch_all(raw: Any, sql: str) -> list[Any]:
    cur: Any = raw.cursor(binary=True)
    try:
        cur.execute(sql)
        return list(cur.fetchall())
    finally:
        cur.close()

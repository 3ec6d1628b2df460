"""The mixing index's full load on PostgreSQL as a few large values: each column of an id range
aggregated into one `bytea` (`string_agg`), several ranges read at once on their own
connections.

COPY sends one message per row, and taking 10^6 of them apart in Python cost more than
PostgreSQL took to produce them. Aggregated, a range of 10^6 episodes arrives as 13 values:
numbers in their binary form (`float8send`, `int8send`, decoded by numpy), text joined by NUL
bytes (which PostgreSQL text never holds, so no value can break the split; pyarrow splits it).
Every aggregate of one query sees the rows in the same order, so the columns stay aligned. The
ranges are cut at quantiles of a page sample of ids; each part stays far below PostgreSQL's
1 GB limit on one value, and the reader sorts the whole by dataset and id afterwards.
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

_TEXT = "string_agg(convert_to(coalesce({0}, ''), 'UTF8'), '\\x00'::bytea)"
_FLOAT = "string_agg(float8send(coalesce(CAST({0} AS float8), 'NaN'::float8)), ''::bytea)"
# In NAMES' order: the same columns as service/mixing/reads.py's query, operator '' when NULL.
_SELECT = ", ".join(
    [
        "count(*)",
        *(_TEXT.format(c) for c in ("dataset", "id", "sha256", "task", "embodiment")),
        *(_TEXT.format(c) for c in ("robot_id", "operator", "status")),
        "string_agg(CASE WHEN success IS NULL THEN '2' WHEN success THEN '1' ELSE '0' END, '')",
        "string_agg(int8send(CAST(round(extract(epoch FROM created_at) * 1000000) AS bigint)),"
        " ''::bytea)",
        *(_FLOAT.format(c) for c in ("length", "jerk", "cameras")),
    ]
)
TEXT_COLUMNS = 8  # dataset .. status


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
    sql = f"SELECT {_SELECT} FROM episodes" + (f" WHERE {' AND '.join(where)}" if where else "")
    cur: Any = raw.cursor(binary=True)  # psycopg's: bytea as bytes, not hex text
    try:
        cur.execute(sql, params)
        row = cur.fetchone()
    finally:
        cur.close()
    if row is None or not row[0]:
        return None
    return _batch(int(row[0]), row[1:])


def _batch(n: int, values: tuple[Any, ...]) -> Any:
    import pyarrow as pa
    import pyarrow.compute as pc

    arrays = []
    for blob in values[:TEXT_COLUMNS]:
        joined = pa.array([bytes(blob)], type=pa.large_binary())
        parts = pc.split_pattern(joined, pattern=b"\x00").flatten()
        if len(parts) != n:
            raise RuntimeError(f"an aggregated text column split into {len(parts)} of {n}")
        arrays.append(parts.cast(pa.large_string()))
    outcome = np.frombuffer(values[TEXT_COLUMNS].encode("ascii"), dtype=np.uint8)
    arrays.append(pa.array(outcome == ord("1"), mask=outcome == ord("2")))
    arrays.append(pa.array(np.frombuffer(values[TEXT_COLUMNS + 1], dtype=">i8").astype(np.int64)))
    for blob in values[TEXT_COLUMNS + 2 :]:
        arrays.append(pa.array(np.frombuffer(blob, dtype=">f8").astype(np.float64)))
    return pa.RecordBatch.from_arrays(arrays, names=list(NAMES))

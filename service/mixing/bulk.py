"""The mixing index's full load on PostgreSQL: `COPY (SELECT ...) TO STDOUT` as CSV, parsed by
pyarrow in record batches into the index's columns.

A fresh replica reads every episode once. Through the driver, each of the 13 values of each
row becomes a Python object before numpy sees it, and that is most of the load's time; COPY
hands over text in large blocks and pyarrow's parser (C++) turns it into typed arrays, so the
only per-row work left in Python is none. The batches keep memory bounded at any size.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import Select
from sqlalchemy.orm import Session

from service.mixing.columns import Vocab

BLOCK = 8 << 20  # CSV bytes pyarrow parses per record batch

# The read's columns, in order, and how pyarrow should type them.
NAMES = (
    "dataset",
    "id",
    "sha256",
    "task",
    "embodiment",
    "robot",
    "operator",
    "status",
    "success",
    "created",
    "length",
    "jerk",
    "cameras",
)


class _CopyStream(io.RawIOBase):
    """A file over the COPY's blocks, for pyarrow's streaming reader."""

    def __init__(self, copy: Any) -> None:
        self._blocks = iter(copy)
        self._rest = memoryview(b"")
        self.seen = 0  # bytes handed on

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        while not self._rest:
            block = next(self._blocks, None)
            if block is None:
                return 0
            self._rest = memoryview(block)
        n = min(len(buffer), len(self._rest))
        buffer[:n] = self._rest[:n]
        self._rest = self._rest[n:]
        self.seen += n
        return n


def copy_batches(session: Session, query: Select[Any]) -> Iterator[Any]:
    """`query`'s rows (its columns as NAMES) as pyarrow record batches."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    conn = session.connection()
    # COPY takes no bound parameters: the full load's only constants are literals.
    sql = str(query.compile(dialect=conn.dialect, compile_kwargs={"literal_binds": True}))
    types = {
        "success": pa.bool_(),
        "created": pa.int64(),
        "length": pa.float64(),
        "jerk": pa.float64(),
        "cameras": pa.float64(),
    }
    raw: Any = conn.connection.dbapi_connection  # psycopg's: COPY is its own API
    with raw.cursor() as cur, cur.copy(f"COPY ({sql}) TO STDOUT WITH (FORMAT csv)") as copy:
        stream = _CopyStream(copy)
        try:
            reader = _open(pcsv, pa, io.BufferedReader(stream, buffer_size=1 << 20), types)
        except pa.ArrowInvalid:
            if stream.seen:
                raise
            return  # no episodes: pyarrow refuses an empty file
        yield from reader


def _open(pcsv: Any, pa: Any, stream: Any, types: dict[str, Any]) -> Any:
    return pcsv.open_csv(
        stream,
        read_options=pcsv.ReadOptions(column_names=list(NAMES), block_size=BLOCK),
        parse_options=pcsv.ParseOptions(newlines_in_values=True),
        convert_options=pcsv.ConvertOptions(
            column_types={**{n: pa.string() for n in NAMES if n not in types}, **types},
            # PostgreSQL's CSV: NULL is an empty unquoted field, "" an empty string.
            null_values=[""],
            strings_can_be_null=True,
            quoted_strings_can_be_null=False,
            true_values=["t"],
            false_values=["f"],
        ),
    )


def codes(array: Any, vocab: Vocab) -> npt.NDArray[np.int32]:
    """A string column as codes into `vocab` (one lookup per distinct value)."""
    encoded = array.dictionary_encode()
    table = np.array([vocab.code(v) for v in encoded.dictionary.to_pylist()], dtype=np.int32)
    out: npt.NDArray[np.int32] = table[encoded.indices.to_numpy(zero_copy_only=False)]
    return out


def fixed(array: Any, width: int) -> npt.NDArray[Any]:
    """A column of `width`-character ASCII strings (ids, hashes) as numpy bytes, zero-copy when
    every value has exactly that width."""
    import pyarrow as pa

    binary = array.cast(pa.binary())
    n = len(binary)
    if n and binary.null_count == 0:
        offsets = np.frombuffer(binary.buffers()[1], dtype=np.int32)[
            binary.offset : binary.offset + n + 1
        ]
        if offsets[-1] - offsets[0] == n * width and np.all(np.diff(offsets) == width):
            data = np.frombuffer(binary.buffers()[2], dtype=np.uint8)
            start = int(offsets[0])
            return data[start : start + n * width].copy().view(f"S{width}")
    return np.array([v or b"" for v in binary.to_pylist()], dtype=f"S{width}")


def floats(array: Any) -> npt.NDArray[np.float64]:
    """NULL becomes NaN, as the tuple path's None does."""
    out: npt.NDArray[np.float64] = array.to_numpy(zero_copy_only=False).astype(np.float64)
    return out


def outcomes(array: Any) -> npt.NDArray[np.int8]:
    """success as -1 (unknown), 0 or 1."""
    import pyarrow.compute as pc

    filled = pc.fill_null(pc.cast(array, "int8"), -1)
    out: npt.NDArray[np.int8] = filled.to_numpy(zero_copy_only=False).astype(np.int8)
    return out

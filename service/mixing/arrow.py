"""pyarrow arrays as the mixing index's numpy columns: the full load on PostgreSQL
(service/mixing/aggregate.py) hands its columns over as pyarrow arrays, and these turn them
into codes, fixed-width bytes, floats and outcomes without a Python object per value.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from service.mixing.columns import Vocab

# The full load's columns, in order (service/mixing/reads.py reads them by position).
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
    "duration",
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

    if array.type == pa.binary(width) and array.null_count == 0:  # back to back already
        data = np.frombuffer(array.buffers()[1], dtype=np.uint8)
        return data[array.offset * width : (array.offset + len(array)) * width].view(f"S{width}")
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

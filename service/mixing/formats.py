"""A manifest's wire formats, from its head and entry columns (manifest.columns): pure code.

- `json`: one document, `{...head, "entries": [{episode_id, dataset, task, mcap_url, sha256}]}`.
- `ndjson`: the head on the first line, then one entry per line (streamed).
- `columnar`: the head as JSON, then the entries as fixed-width little-endian arrays — what the
  Python client asks for, because parsing 10^5 JSON objects costs more than building them.
  Layout (docs/mixing.md): the 8 magic bytes `WMIXCOL1`, the header length as a little-endian
  u32, the header (UTF-8 JSON: the head plus `columns`, `tables` and `mcap_url`), zero padding
  to a multiple of 8, then each column's bytes at the offset the header gives (from the start
  of the data section, every offset a multiple of 8).

Ids and digests are hex and names are escaped once, so entries are joined from bytes
templates rather than dumped one by one.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

MAGIC = b"WMIXCOL1"
COLUMNAR_TYPE = "application/vnd.winnow.manifest+columnar"
CHUNK = 10_000  # ndjson entries per streamed chunk

Cols = dict[str, npt.NDArray[Any]]


def _dumps(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def _entries(cols: Cols, datasets: list[str], tasks: list[str], mcap_url: str) -> list[bytes]:
    head, tail = (part.encode() for part in mcap_url.split("{id}"))
    ds = [_dumps(d) for d in datasets]
    tk = [_dumps(t) for t in tasks]
    template = (
        b'{"episode_id":"%s","dataset":%s,"task":%s,"mcap_url":"'
        + head.replace(b"%", b"%%")
        + b"%s"
        + tail.replace(b"%", b"%%")
        + b'","sha256":"%s"'
    )
    rows = zip(
        cols["episode_id"].tolist(),
        cols["dataset"].tolist(),
        cols["task"].tolist(),
        cols["sha256"].tolist(),
        strict=True,
    )
    out = [template % (e, ds[d], tk[t], e, s) + b"}" for e, d, t, s in rows]
    keep = cols.get("keep")
    if keep is not None:
        for i, (a, b) in enumerate(keep.tolist()):
            if not (math.isnan(a) or math.isnan(b)):
                out[i] = out[i][:-1] + b',"keep":' + _dumps([a, b]) + b"}"
    return out


def to_json(
    head: dict[str, Any], cols: Cols, datasets: list[str], tasks: list[str], mcap_url: str
) -> bytes:
    entries = _entries(cols, datasets, tasks, mcap_url)
    return _dumps(head)[:-1] + b',"entries":[' + b",".join(entries) + b"]}"


def to_ndjson(
    head: dict[str, Any],
    chunks: Iterable[Cols],
    datasets: list[str],
    tasks: list[str],
    mcap_url: str,
) -> Iterator[bytes]:
    """The head line, then each chunk's entries: memory stays one chunk, whatever n is."""
    yield _dumps(head) + b"\n"
    for cols in chunks:
        entries = _entries(cols, datasets, tasks, mcap_url)
        if entries:
            yield b"\n".join(entries) + b"\n"


DTYPES = {"episode_id": "S32", "dataset": "<u4", "task": "<u4", "sha256": "S64", "keep": "<f8"}


def to_columnar(
    head: dict[str, Any],
    n: int,
    names: Sequence[str],
    column: Callable[[str, int, int], npt.NDArray[Any]],
    datasets: list[str],
    tasks: list[str],
    mcap_url: str,
    chunk: int | None = None,
) -> Iterator[bytes]:
    """The columnar manifest in pieces: the header, then each column `chunk` rows at a time
    (`column(name, lo, hi)` gives rows lo..hi), so a 10^7-entry manifest is never whole."""
    step = chunk or CHUNK * 10
    described, offset = [], 0
    for name in names:
        shape = [n, 2] if name == "keep" else [n]
        size = math.prod(shape) * np.dtype(DTYPES[name]).itemsize
        described.append({"name": name, "dtype": DTYPES[name], "shape": shape, "offset": offset})
        offset += size + (-size % 8)
    header = _dumps(
        {
            **head,
            "columns": described,
            "tables": {"dataset": datasets, "task": tasks},
            "mcap_url": mcap_url,
        }
    )
    prefix = MAGIC + struct.pack("<I", len(header)) + header
    yield prefix + b"\0" * (-len(prefix) % 8)
    for name in names:
        size = 0
        for lo in range(0, n, step):
            data = np.ascontiguousarray(column(name, lo, min(n, lo + step)), DTYPES[name])
            size += data.nbytes
            yield data.tobytes()
        if size % 8:
            yield b"\0" * (-size % 8)

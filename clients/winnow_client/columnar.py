"""Read `GET /mix?format=columnar`: the manifest's head as JSON, its entries as numpy arrays.

Parsing 10^5 JSON entry objects costs more than the server takes to choose them; here the
entries stay columns (`episode_id`, `sha256`, `dataset`, `task`, and `keep` when trimmed) until
someone asks for dicts. A `Manifest` reads like the JSON document: `m["weights"]`,
`m["entries"]` (built on first use), `dict(m)` or `m.to_dict()` is what `format=json` returns.

Layout: b"WMIXCOL1", the header length (little-endian u32), the header (UTF-8 JSON), zero
padding to a multiple of 8, then the data section; each column lies at its header `offset`
from the start of the data section.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

MAGIC = b"WMIXCOL1"
MEDIA_TYPE = "application/vnd.winnow.manifest+columnar"
_LAYOUT = ("columns", "tables", "mcap_url")


class ManifestFormatError(ValueError):
    """The bytes are not a columnar manifest this client understands."""


class Manifest(Mapping[str, Any]):
    def __init__(
        self,
        head: dict[str, Any],
        columns: dict[str, npt.NDArray[Any]],
        tables: dict[str, Any],
        entries: list[dict[str, Any]] | None = None,
    ) -> None:
        self.head = head
        self.columns = columns
        self.datasets: list[str] = list(tables["dataset"])
        self.tasks: list[str] = list(tables["task"])
        self.mcap_url: str = tables["mcap_url"]
        self._entries = entries

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> Manifest:
        """The same view over a `format=json` document (its entries are kept as they came:
        presigned URLs differ per entry)."""
        entries = list(body.get("entries", []))
        head = {k: v for k, v in body.items() if k != "entries"}
        datasets = sorted({e["dataset"] for e in entries})
        tasks = sorted({e["task"] for e in entries})
        ds = {d: i for i, d in enumerate(datasets)}
        tk = {t: i for i, t in enumerate(tasks)}
        columns = {
            "episode_id": np.array([e["episode_id"] for e in entries], dtype="S32"),
            "dataset": np.array([ds[e["dataset"]] for e in entries], dtype=np.uint32),
            "task": np.array([tk[e["task"]] for e in entries], dtype=np.uint32),
            "sha256": np.array([e["sha256"] for e in entries], dtype="S64"),
        }
        tables = {"dataset": datasets, "task": tasks, "mcap_url": "/episodes/{id}/mcap"}
        return cls(head, columns, tables, entries)

    # --- columns -------------------------------------------------------------------------

    @property
    def episode_ids(self) -> list[str]:
        return [e.decode() for e in self.columns["episode_id"].tolist()]

    @property
    def dataset_of(self) -> npt.NDArray[np.uint32]:
        """Each entry's index into `datasets`."""
        return self.columns["dataset"]

    def __len__(self) -> int:
        return len(self.head) + 1

    # --- the JSON view -------------------------------------------------------------------

    @property
    def entries(self) -> list[dict[str, Any]]:
        if self._entries is None:
            c = self.columns
            head, tail = self.mcap_url.split("{id}")
            ds, tk = self.datasets, self.tasks
            out = []
            rows = zip(
                c["episode_id"].tolist(),
                c["dataset"].tolist(),
                c["task"].tolist(),
                c["sha256"].tolist(),
                strict=True,
            )
            for e, d, t, s in rows:
                eid = e.decode()
                out.append(
                    {
                        "episode_id": eid,
                        "dataset": ds[d],
                        "task": tk[t],
                        "mcap_url": head + eid + tail,
                        "sha256": s.decode(),
                    }
                )
            if "keep" in c:
                for entry, (a, b) in zip(out, c["keep"].tolist(), strict=True):
                    if not (math.isnan(a) or math.isnan(b)):
                        entry["keep"] = [a, b]
            self._entries = out
        return self._entries

    def __getitem__(self, key: str) -> Any:
        if key == "entries":
            return self.entries
        return self.head[key]

    def __iter__(self) -> Iterator[str]:
        yield from self.head
        yield "entries"

    def to_dict(self) -> dict[str, Any]:
        return {**self.head, "entries": self.entries}

    def __repr__(self) -> str:
        return f"<Manifest {self.head.get('id')} n={self.head.get('n')}>"


def parse(data: bytes) -> Manifest:
    if data[:8] != MAGIC:
        raise ManifestFormatError("not a columnar manifest (bad magic bytes)")
    if len(data) < 12:
        raise ManifestFormatError("columnar manifest cut short in its header")
    (size,) = struct.unpack_from("<I", data, 8)
    end = 12 + size
    if end > len(data):
        raise ManifestFormatError("columnar manifest cut short in its header")
    header = json.loads(data[12:end])
    base = end + (-end % 8)
    columns: dict[str, npt.NDArray[Any]] = {}
    for col in header["columns"]:
        dtype = np.dtype(col["dtype"])
        shape = tuple(col["shape"])
        count = math.prod(shape)
        start = base + int(col["offset"])
        if start + count * dtype.itemsize > len(data):
            raise ManifestFormatError(f"column {col['name']!r} runs past the end of the body")
        columns[col["name"]] = np.frombuffer(data, dtype, count, start).reshape(shape)
    tables = {**header["tables"], "mcap_url": header["mcap_url"]}
    head = {k: v for k, v in header.items() if k not in _LAYOUT}
    return Manifest(head, columns, tables)

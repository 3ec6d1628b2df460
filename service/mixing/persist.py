"""The mixing index on disk, so a restarted API process reads a file and the changes since,
not 10^6 rows.

One `.npz` per data directory: every segment's columns plus a JSON header with the format
version, the eligibility marks it was taken at (service/db/generation.py), the string tables
its codes index, and the database's token (a random number migration 0009 stores in
`counters`). A file is used only when all of these check out: same format, same database,
marks none of which is ahead of the database's (a restored backup is older than the file: the
file is ignored), and columns of the
expected types and lengths, ids sorted. Anything else means a full load, never a wrong index.
Written to a temporary name and renamed, so a crash mid-write leaves the old file or none.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from winnow_client.ops import atomic_file

from service.db.generation import Marks
from service.mixing.columns import CODED, COLUMNS, Columns, Vocab

if TYPE_CHECKING:
    from service.mixing.index import Snapshot

log = logging.getLogger(__name__)

# 2: the jerk column holds jerk_per_s3; 3: robot and operator columns; 4: cameras; 5: marks
FORMAT = 5
FILENAME = "mix-index.npz"


def save(directory: Path, snap: Snapshot, token: int) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    names = sorted(snap.segments)
    header = {
        "format": FORMAT,
        "token": token,
        "generation": snap.generation,
        "marks": list(snap.marks),
        "datasets": names,
        "columns": list(COLUMNS),
        **{kind: list(snap.vocab(col).names) for col, kind in CODED.items()},
        "statuses": list(snap.statuses.names),
        "reasons": list(snap.reasons.names),
    }
    arrays: dict[str, npt.NDArray[Any]] = {
        "header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    }
    for i, name in enumerate(names):
        for col, values in snap.segments[name].cols.items():
            arrays[f"{i}.{col}"] = values
    target = directory / FILENAME
    # Threads or processes sharing the directory each write under a name of their own.
    with atomic_file(target, prefix=f".{FILENAME}.", suffix=".tmp") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]
    return target


def sweep(directory: Path, older_than_s: float = 3600) -> None:
    """Remove what writers that crashed mid-write left behind."""
    cutoff = time.time() - older_than_s
    for stale in directory.glob(f".{FILENAME}.*.tmp"):
        with contextlib.suppress(OSError):
            if stale.stat().st_mtime < cutoff:
                stale.unlink()


def restore(
    directory: Path,
    token: int,
    marks_now: Marks,
    vocabs: dict[str, Vocab],
) -> tuple[Marks, dict[str, Columns]] | None:
    """(marks, columns by dataset) with codes moved into `vocabs`, or None."""
    path = directory / FILENAME
    if not path.exists():
        return None
    sweep(directory)
    try:
        return _restore(path, token, marks_now, vocabs)
    except (OSError, ValueError, KeyError, IndexError, zipfile.BadZipFile) as exc:
        log.warning("ignoring the mixing index file %s: %s", path, exc)
        return None


def _restore(
    path: Path, token: int, marks_now: Marks, vocabs: dict[str, Vocab]
) -> tuple[Marks, dict[str, Columns]] | None:
    with np.load(path, allow_pickle=False) as data:
        header = json.loads(bytes(data["header"]))
        if header["format"] != FORMAT or header["columns"] != list(COLUMNS):
            raise ValueError("written by another version")
        if header["token"] != token:
            raise ValueError("written for another database")
        marks = tuple(int(m) for m in header["marks"])
        if len(marks) != len(marks_now):
            raise ValueError("taken with another number of eligibility rows")
        if any(m > now for m, now in zip(marks, marks_now, strict=True)):
            raise ValueError(
                f"ahead of the database (marks {list(marks)} against {list(marks_now)}): "
                "restored from a backup?"
            )
        remap = {
            kind: np.array([vocabs[kind].code(n) for n in header[kind]] or [0], dtype=np.int64)
            for kind in (*CODED.values(), "statuses")
        }
        bits = [vocabs["reasons"].code(n) for n in header["reasons"]]
        out: dict[str, Columns] = {}
        for i, name in enumerate(header["datasets"]):
            cols = {col: data[f"{i}.{col}"] for col in COLUMNS}
            _check(cols, name)
            for col, kind in CODED.items():
                cols[col] = remap[kind][cols[col]].astype(np.int32)
            cols["status"] = remap["statuses"][cols["status"]].astype(np.int8)
            cols["flags"] = _move_bits(cols["flags"], bits)
            out[name] = cols
    return marks, out


def _check(cols: Columns, name: str) -> None:
    n = cols["id"].size
    for col, (dtype, _) in COLUMNS.items():
        if cols[col].dtype != np.dtype(dtype) or cols[col].shape != (n,):
            raise ValueError(f"{name}.{col}: {cols[col].dtype}{cols[col].shape} is not {dtype}")
    if n > 1 and not bool(np.all(cols["id"][1:] > cols["id"][:-1])):
        raise ValueError(f"{name}: ids are not sorted")


def _move_bits(flags: npt.NDArray[np.uint64], targets: list[int]) -> npt.NDArray[np.uint64]:
    """Bit i of each mask becomes bit targets[i]."""
    if targets == list(range(len(targets))):
        return flags
    out = np.zeros_like(flags)
    for old, new in enumerate(targets):
        out |= ((flags >> np.uint64(old)) & np.uint64(1)) << np.uint64(new)
    return out

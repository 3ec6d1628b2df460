"""The mixing index's schema: its columns, and the string tables their codes index."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

FAILED = "failed_episode"
VERDICTS = {"keep": 1, "drop": 2}

# name -> (dtype, value when the database has none)
COLUMNS: dict[str, tuple[Any, Any]] = {
    "id": ("S32", b""),
    "sha256": ("S64", b""),
    "task": (np.int32, 0),
    "embodiment": (np.int32, 0),
    "robot": (np.int32, 0),  # the robot id
    "operator": (np.int32, 0),  # "" when none
    "status": (np.int8, 0),
    "success": (np.int8, -1),  # -1 unknown, 0 failed, 1 succeeded
    "created": (np.int64, 0),  # microseconds since the epoch, UTC
    "length": (np.float64, math.nan),
    "jerk": (np.float64, math.nan),
    "cameras": (np.float64, math.nan),  # episodes.cameras: the camera_missing rule
    "duration": (np.float64, math.nan),  # episodes.duration: what the length rule judges
    "flags": (np.uint64, 0),  # one bit per stored flag reason (Vocab.reasons)
    "verdict": (np.int8, 0),  # 0 none, VERDICTS otherwise
    "fail_u": (np.float64, math.nan),  # kept_failure's draw, for flagged failures only
}

Columns = dict[str, npt.NDArray[Any]]
# Columns of codes into a vocabulary, and the vocabulary's name (Snapshot attribute, file key).
CODED = {"task": "tasks", "embodiment": "embodiments", "robot": "robots", "operator": "operators"}


class Vocab:
    """Append-only string tables: codes stay valid in every snapshot that used them."""

    def __init__(self, names: Iterable[str] = ()) -> None:
        self.names: list[str] = []
        self._codes: dict[str, int] = {}
        self._lock = threading.Lock()  # requests and a refresh may meet a new name together
        for name in names:
            self.code(name)

    def code(self, name: str) -> int:
        c = self._codes.get(name)
        if c is not None:
            return c
        with self._lock:
            c = self._codes.get(name)
            if c is None:
                self._check_room()
                c = len(self.names)
                self.names.append(name)
                self._codes[name] = c
        return c

    def _check_room(self) -> None:
        pass

    def codes(self, values: Sequence[str]) -> npt.NDArray[np.int32]:
        table = {v: self.code(v) for v in set(values)}  # few distinct values, many rows
        return np.fromiter(map(table.__getitem__, values), dtype=np.int32, count=len(values))

    def known(self, names: Iterable[str]) -> list[int]:
        return [self._codes[n] for n in names if n in self._codes]


class Reasons(Vocab):
    def _check_room(self) -> None:
        if len(self.names) >= 64:
            raise RuntimeError("more than 64 distinct flag reasons: the index's bitmask is full")

    def bits(self, names: Iterable[str]) -> int:
        return sum(1 << c for c in self.known(names))

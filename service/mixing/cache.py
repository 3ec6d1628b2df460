"""Finished manifests kept in the API process, keyed by the request and the eligibility
generation: the same `/mix` twice, with nothing written in between, is answered from memory.

A manifest is a pure function of its parameters and the data under them, and any write that
can change that data bumps the generation (service/db/generation.py), so a cached answer is
never served after the data moved. Bounded by entries and by bytes.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable

MAX_ENTRIES = 8
MAX_BYTES = 256 * 1024 * 1024


class ResponseCache:
    def __init__(self, max_entries: int = MAX_ENTRIES, max_bytes: int = MAX_BYTES) -> None:
        self._max_entries = max_entries
        self._max_bytes = max_bytes
        self._lock = threading.Lock()
        self._items: OrderedDict[Hashable, bytes] = OrderedDict()
        self._bytes = 0
        self.hits = 0

    def get(self, key: Hashable) -> bytes | None:
        with self._lock:
            data = self._items.get(key)
            if data is not None:
                self._items.move_to_end(key)
                self.hits += 1
            return data

    def put(self, key: Hashable, data: bytes) -> None:
        if len(data) > self._max_bytes // 2:
            return  # one huge manifest would push out everything else
        with self._lock:
            old = self._items.pop(key, None)
            self._bytes -= len(old) if old is not None else 0
            self._items[key] = data
            self._bytes += len(data)
            while len(self._items) > self._max_entries or self._bytes > self._max_bytes:
                _, dropped = self._items.popitem(last=False)
                self._bytes -= len(dropped)

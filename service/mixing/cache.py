"""Eligible pools kept in the API process between requests, keyed by the filters and the
eligibility generation: a warm `/mix` reads one counter instead of 10^6 rows.

Any write that can change eligibility bumps the generation (service/db/generation.py), so a
cached pool is never served after the data under it moved.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

from sqlalchemy.orm import Session

from service.db import generation
from service.mixing.eligibility import Filters, pools
from service.mixing.manifest import Pool

MAX_ENTRIES = 16


class PoolCache:
    def __init__(self, max_entries: int = MAX_ENTRIES) -> None:
        self._max = max_entries
        self._lock = threading.Lock()
        self._items: OrderedDict[Filters, tuple[int, list[Pool]]] = OrderedDict()

    def get(self, session: Session, filters: Filters) -> list[Pool]:
        gen = generation.current(session)
        with self._lock:
            hit = self._items.get(filters)
            if hit is not None and hit[0] == gen:
                self._items.move_to_end(filters)
                return hit[1]
        fresh = pools(session, filters)
        with self._lock:
            self._items[filters] = (gen, fresh)
            self._items.move_to_end(filters)
            while len(self._items) > self._max:
                self._items.popitem(last=False)
        return fresh

"""Results derived from one segment of the mixing index (pools by filters, relative judgements,
quality), kept with the segment they came from.

A segment is immutable, so a result stays true for it; a refresh makes new segments and their
memos start empty, except results that read only columns the refresh left as the very same
arrays (`carry`).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from service.mixing.index import Segment

ENTRIES = 32  # derived results kept per segment (pools for distinct filters)
# Kinds of result (a key's first item) that depend on nothing but these columns of the segment.
COLUMNS_OF = {"judged": ("id", "status", "flags", "length", "jerk", "cameras", "task", "duration")}
_lock = threading.Lock()
T = TypeVar("T")


def memo(seg: Segment, key: Any, make: Callable[[], T]) -> T:
    """`make()`, kept with the segment: computed again only for a new segment version."""
    with _lock:
        kept: OrderedDict[Any, Any] = seg.memo.setdefault("_lru", OrderedDict())
        if key in kept:
            kept.move_to_end(key)
            return kept[key]  # type: ignore[no-any-return]
    value = make()  # outside the lock: two threads may both compute it, both get the same
    with _lock:
        kept[key] = value
        while len(kept) > ENTRIES:
            kept.popitem(last=False)
    return value


def carry(old: Segment, new: Segment) -> None:
    """Give `new` the results of `old` whose columns (COLUMNS_OF) are the same arrays in both:
    judging a large dataset's outliers again after a review, which changes only verdicts, took
    a fifth of the refresh."""
    with _lock:
        kept = [
            (key, value)
            for key, value in old.memo.get("_lru", {}).items()
            if (columns := COLUMNS_OF.get(key[0])) is not None
            and all(new.cols[c] is old.cols[c] for c in columns)
        ]
        if kept:
            new.memo.setdefault("_lru", OrderedDict()).update(kept)

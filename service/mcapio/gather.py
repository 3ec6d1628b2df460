"""Fixed-width rows of bytes at many offsets of one buffer, for the vectorised readers."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt


def rows_at(raw: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64], width: int) -> Any:
    """`raw[start : start + width]` for each start, as rows (every row must lie within
    `raw`). Where the starts are evenly spaced (one channel, or channels interleaved at one
    rate, as recorders write them) the rows are a strided view of `raw`: no index array of
    n × width to build and gather."""
    if len(starts) > 1:
        stride = int(starts[1] - starts[0])
        if stride >= width and bool((np.diff(starts) == stride).all()):
            view = np.lib.stride_tricks.as_strided(
                raw[int(starts[0]) :], shape=(len(starts), width), strides=(stride, 1)
            )
            return view  # a view of `raw`: concatenate (or the caller) copies it
    return raw[starts[:, None] + np.arange(width)]

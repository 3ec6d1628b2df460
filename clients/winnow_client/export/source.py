"""What an export is made of: one episode's decoded streams, with its provenance."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


@dataclass
class Camera:
    """One camera's frames, each an encoded image (JPEG or PNG bytes), in log-time order."""

    times_ns: I64
    frames: list[bytes]
    errors: int = 0  # frames that did not decode (left out, and reported)


@dataclass
class SourceEpisode:
    key: str  # the Winnow episode id, or the file's name for a local conversion
    task: str
    action_ns: I64
    action: F64  # (steps, action dims)
    state_ns: I64 | None = None
    state: F64 | None = None  # (samples, state dims), on its own clock
    cameras: dict[str, Camera] = field(default_factory=dict)
    # Where it came from and what curation said of it: episode id, sha256, dataset, robot id,
    # operator, flags, verdict (written into the episodes metadata of every format).
    provenance: dict[str, Any] = field(default_factory=dict)
    keep: tuple[int, int] | None = None  # [start, end) action steps without idle head/tail
    repeats: int = 1  # how often the manifest lists it
    weight: float = 1.0  # the curation weight of its frames (before repeats)
    group: str = ""  # its value of the split key
    sha256: str = ""

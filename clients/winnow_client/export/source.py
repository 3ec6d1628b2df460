"""What an export is made of: one episode's decoded streams, with its provenance."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


JPEG, PNG = b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"


def check_encoded(data: bytes) -> bytes:
    """`data` when it is a whole JPEG or PNG, else ValueError. A cut-short frame (a dropped
    packet, a recorder killed mid-write) lacks its end marker: checking for it costs nothing,
    decoding every frame would."""
    if data.startswith(JPEG):
        end = b"\xff\xd9"
    elif data.startswith(PNG):
        end = b"IEND\xae\x42\x60\x82"
    else:
        raise ValueError("a compressed frame that is neither JPEG nor PNG")
    if not data.rstrip(b"\x00").endswith(end):
        raise ValueError(f"a frame of {len(data)} bytes that is cut short (no end marker)")
    return data


def camera_key(topic: str) -> str:
    """The feature name of a camera topic: `/camera/wrist/image_raw` ->
    `observation.images.camera_wrist_image_raw`."""
    return "observation.images." + ("_".join(p for p in topic.split("/") if p) or "camera")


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

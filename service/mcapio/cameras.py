"""Camera streams sampled for scoring, in the same pass over the file as the mapped topics.

Every frame's log time is kept (frame rate, gaps, start and stop), but only a bounded sample
of frames is decoded: at most `per_second` per camera, each at reduced size (JPEG decodes at
1/2, 1/4 or 1/8 scale through libjpeg's DCT scaling; raw frames are strided) and kept as a
small grayscale array. Image bytes are never held for the whole episode: a frame that is not
sampled is never copied out of its chunk.
"""

from __future__ import annotations

import io
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from winnow_client.export.source import check_encoded

from service.mcapio.images import COMPRESSED, RAW, _bytes, _get, raw_pixels
from service.mcapio.reader import Batch, ChannelInfo, SchemaInfo

ENDS = (b"\xff\xd9", b"IEND\xae\x42\x60\x82")  # JPEG EOI, PNG IEND
SAMPLES_PER_SECOND = 4.0
SAMPLE_SIZE = 160  # pixels on the longer side, at least


@dataclass
class CameraSample:
    topic: str
    schema: str
    times: list[int] = field(default_factory=list)  # every frame's log time
    sample_ns: list[int] = field(default_factory=list)
    gray: list[npt.NDArray[np.uint8]] = field(default_factory=list)  # small, 0..255
    errors: int = 0  # sampled frames that did not decode
    first_error: str = ""
    first_error_ns: int | None = None
    size: tuple[int, int] | None = None  # (width, height) of the recorded frames

    @property
    def times_ns(self) -> npt.NDArray[np.int64]:
        return np.sort(np.asarray(self.times, dtype=np.int64))


def _gray_from_bytes(data: bytes, size: int) -> tuple[npt.NDArray[np.uint8], tuple[int, int]]:
    from PIL import Image

    with Image.open(io.BytesIO(check_encoded(data))) as im:
        full = im.size
        if im.format == "JPEG":  # the largest DCT reduction that keeps `size` pixels across
            im.draft("L", (size, 1))
        gray = im.convert("L")
        if gray.size[0] > 2 * size:
            gray.thumbnail((size, size * gray.size[1] // gray.size[0] + 1))
        return np.asarray(gray, dtype=np.uint8), full


def _gray_from_raw(msg: Any, size: int) -> tuple[npt.NDArray[np.uint8], tuple[int, int]]:
    rgb = raw_pixels(msg)
    h, w = rgb.shape[:2]
    k = max(1, max(h, w) // size)
    small = rgb[::k, ::k].astype(np.float32)
    gray = small @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return np.clip(gray, 0, 255).astype(np.uint8), (w, h)


class CameraSampler:
    """Collects camera samples as batches stream by (`decode_episode(..., cameras=...)`)."""

    def __init__(
        self,
        topics: Collection[str] | None = None,
        per_second: float = SAMPLES_PER_SECOND,
        size: int = SAMPLE_SIZE,
    ) -> None:
        self.topics = set(topics) if topics is not None else None
        self.period_ns = int(1e9 / per_second)
        self.size = size
        self.cameras: dict[str, CameraSample] = {}
        self._next: dict[int, int] = {}
        self.not_scored: dict[str, str] = {}

    def wants(self, channel: ChannelInfo, schema: SchemaInfo | None) -> bool:
        if schema is None or (self.topics is not None and channel.topic not in self.topics):
            return False
        if schema.name in COMPRESSED or schema.name in RAW:
            return True
        if "CompressedVideo" in schema.name:
            self.not_scored[channel.topic] = f"{schema.name} (video) is not decoded yet"
        return False

    def on_batch(
        self, channel: ChannelInfo, schema: SchemaInfo | None, batch: Batch, decoder: Any
    ) -> None:
        assert schema is not None
        cam = self.cameras.get(channel.topic)
        if cam is None:
            cam = self.cameras[channel.topic] = CameraSample(channel.topic, schema.name)
        times = np.asarray(batch.times, dtype=np.int64).tolist()
        cam.times.extend(times)
        starts, stops = np.asarray(batch.starts).tolist(), np.asarray(batch.stops).tolist()
        nxt = self._next.get(channel.id, -(2**62))
        # In CDR and ROS 1 a compressed image's bytes end the message: every frame's end
        # marker can be checked without decoding it, so a cut-short frame is never missed.
        tail_check = schema.name in COMPRESSED and channel.message_encoding in ("cdr", "ros1")
        for t, a, b in zip(times, starts, stops, strict=True):
            if tail_check and not batch.data[max(a, b - 12) : b].rstrip(b"\x00").endswith(ENDS):
                cam.errors += 1
                if not cam.first_error:
                    cam.first_error, cam.first_error_ns = "a frame cut short (no end marker)", t
                continue
            if t < nxt:
                continue
            nxt = t + self.period_ns
            try:
                msg = decoder(batch.data[a:b])
                if schema.name in RAW:
                    gray, full = _gray_from_raw(msg, self.size)
                else:
                    gray, full = _gray_from_bytes(_bytes(_get(msg, "data")), self.size)
            except Exception as exc:  # a bad frame fails that frame, never the camera
                cam.errors += 1
                if not cam.first_error:
                    cam.first_error, cam.first_error_ns = f"{type(exc).__name__}: {exc}", t
                continue
            cam.size = cam.size or full
            cam.sample_ns.append(t)
            cam.gray.append(gray)
        self._next[channel.id] = nxt

"""`foxglove.CompressedVideo` frames, decoded with FFmpeg through PyAV.

Each message holds one frame's packets (H.264 / H.265 in Annex B, VP9, AV1), so a frame can
only be decoded after every frame back to the last keyframe: scoring feeds a decoder every
message of the stream in order, and the frames endpoint starts at the keyframe before the
frame it wants. Decoded frames are turned into small grayscale arrays (or one RGB picture)
by FFmpeg's own scaler, never at full size in numpy.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import numpy.typing as npt

# The `format` field's values (Foxglove's schema) and FFmpeg's decoder for each.
CODECS = {"h264": "h264", "h265": "hevc", "hevc": "hevc", "vp9": "vp9", "av1": "libdav1d"}


class VideoError(ValueError):
    pass


def codec_of(fmt: str) -> str:
    codec = CODECS.get(fmt.strip().lower())
    if codec is None:
        raise VideoError(f"video format {fmt!r} is not one of {sorted(CODECS)}")
    return codec


def _nal_types(data: bytes, hevc: bool) -> Iterator[int]:
    """The NAL unit types of an Annex B byte stream (start codes 00 00 01 / 00 00 00 01)."""
    i = data.find(b"\x00\x00\x01")
    while i >= 0 and i + 3 < len(data):
        head = data[i + 3]
        yield (head >> 1) & 0x3F if hevc else head & 0x1F
        i = data.find(b"\x00\x00\x01", i + 3)


def is_keyframe(fmt: str, data: bytes) -> bool:
    """Whether decoding can start at this frame: an H.264 IDR (NAL 5), an H.265 IRAP picture
    (NAL 16..23); VP9 and AV1 are not scanned, so only their first frame is taken as one."""
    codec = codec_of(fmt)
    if codec == "h264":
        return any(t == 5 for t in _nal_types(data, hevc=False))
    if codec == "hevc":
        return any(16 <= t <= 23 for t in _nal_types(data, hevc=True))
    return False


class VideoDecoder:
    """One stream's decoder. `feed` takes a frame's packets with an index of the caller's
    (the frame's position in the stream) and returns the frames that came out, each with the
    index it went in with: with frame threading they come out a few frames late."""

    def __init__(self, fmt: str) -> None:
        import av

        self.format = fmt
        self.codec = codec_of(fmt)
        self._ctx: Any = av.CodecContext.create(self.codec, "r")
        # One thread: a worker is one process per core already, and frame threads would
        # only add latency and memory.
        self._ctx.thread_count = 1

    def _packet(self, data: bytes | None, index: int | None) -> Any:
        import av

        if data is None:
            return None
        packet = av.Packet(data)
        packet.pts = packet.dts = index
        return packet

    def feed(self, data: bytes, index: int) -> list[tuple[int, Any]]:
        """Raises VideoError when the packets do not decode."""
        import av

        if not data:  # an empty packet would be taken for the end of the stream
            raise VideoError(f"{self.format} frame is empty")
        try:
            frames = self._ctx.decode(self._packet(data, index))
        except av.error.FFmpegError as exc:
            raise VideoError(f"{self.format} frame does not decode: {exc}") from None
        return [(int(f.pts if f.pts is not None else index), f) for f in frames]

    def flush(self) -> list[tuple[int, Any]]:
        import av

        try:
            frames = self._ctx.decode(None)
        except av.error.FFmpegError:
            return []
        return [(int(f.pts), f) for f in frames if f.pts is not None]


def gray_small(frame: Any, size: int) -> tuple[npt.NDArray[np.uint8], tuple[int, int]]:
    """A decoded frame as a grayscale array about `size` pixels across, and its full size."""
    w, h = int(frame.width), int(frame.height)
    k = max(1, w // size)
    small = frame.reformat(width=max(1, w // k), height=max(1, h // k), format="gray")
    return np.ascontiguousarray(small.to_ndarray()), (w, h)


def rgb(frame: Any) -> npt.NDArray[np.uint8]:
    out: npt.NDArray[np.uint8] = frame.to_ndarray(format="rgb24")
    return out


def decode_near(
    fmt: str, times: npt.NDArray[np.int64], payloads: list[bytes], target_ns: int
) -> tuple[npt.NDArray[np.uint8], int]:
    """The frame nearest `target_ns` of a stream (times in log-time order), as RGB pixels,
    decoded from the last keyframe before it."""
    if not len(payloads):
        raise VideoError("no video frames")
    want = int(np.abs(times - target_ns).argmin())
    start = 0
    for i in range(want, -1, -1):
        if is_keyframe(fmt, payloads[i]):
            start = i
            break
    decoder = VideoDecoder(fmt)
    best: tuple[int, Any] | None = None
    for i in range(start, want + 1):
        try:
            out = decoder.feed(payloads[i], i)
        except VideoError:
            continue  # a broken frame on the way: the next ones may still decode
        for index, frame in out:
            if index <= want and (best is None or index >= best[0]):
                best = (index, frame)
    for index, frame in decoder.flush():
        if index <= want and (best is None or index >= best[0]):
            best = (index, frame)
    if best is None:
        raise VideoError(f"no frame decodes up to {target_ns} ns ({fmt})")
    return rgb(best[1]), int(times[best[0]])

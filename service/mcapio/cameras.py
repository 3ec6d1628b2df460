"""Camera streams sampled for scoring, in the same pass over the file as the mapped topics.

Every frame's log time is kept (frame rate, gaps, start and stop), but only a bounded sample
of frames is decoded: at most `per_second` per camera, each at reduced size (JPEG decodes at
1/2, 1/4 or 1/8 scale through libjpeg's DCT scaling; raw frames are strided) and kept as a
small grayscale array. Image bytes are never held for the whole episode: a frame that is not
sampled is never copied out of its chunk.

Depth cameras (`16UC1` millimetres, `32FC1` metres) are sampled as small float arrays in
metres, NaN where the sensor had no return. Video (`foxglove.CompressedVideo`) has to be
decoded frame after frame from its keyframes, so every frame goes through the decoder as the
stream goes by, and only the sampled ones are scaled down and kept.
"""

from __future__ import annotations

import io
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from winnow_client.export.source import check_encoded

from service.mcapio.decode import DecodeError, Pending, channel_decoder
from service.mcapio.images import (
    COMPRESSED,
    DEPTH,
    RAW,
    VIDEO,
    _bytes,
    _get,
    depth_meters,
    raw_pixels,
)
from service.mcapio.reader import Batch, ChannelInfo, Limits, SchemaInfo, read_messages
from service.mcapio.video import CODECS, VideoDecoder, VideoError, codec_of, gray_small, is_keyframe

ENDS = (b"\xff\xd9", b"IEND\xae\x42\x60\x82")  # JPEG EOI, PNG IEND
SAMPLES_PER_SECOND = 4.0
SAMPLE_SIZE = 160  # pixels on the longer side, at least


@dataclass
class CameraSample:
    topic: str
    schema: str
    times: list[int] = field(default_factory=list)  # every frame's log time
    sample_ns: list[int] = field(default_factory=list)
    # Small frames: grayscale 0..255, or for a depth camera metres (float32, NaN: no return).
    gray: list[npt.NDArray[Any]] = field(default_factory=list)
    depth: bool = False
    before_keyframe: int = 0  # video frames before the stream's first keyframe (not decodable)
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


def _gray_from_raw(msg: Any, size: int) -> tuple[npt.NDArray[Any], tuple[int, int]]:
    if str(_get(msg, "encoding")) in DEPTH:
        meters = depth_meters(msg)
        h, w = meters.shape
        k = max(1, max(h, w) // size)
        return np.ascontiguousarray(meters[::k, ::k]), (w, h)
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
        # Set by `resample`: every frame inside these spans of log time is sampled, none else.
        self.windows: dict[str, list[tuple[int, int]]] | None = None
        self.size = size
        self.cameras: dict[str, CameraSample] = {}
        self._next: dict[int, int] = {}
        self._video: dict[int, _Video] = {}
        self.not_scored: dict[str, str] = {}

    def wants(self, channel: ChannelInfo, schema: SchemaInfo | None) -> bool:
        if schema is None or (self.topics is not None and channel.topic not in self.topics):
            return False
        return schema.name in COMPRESSED or schema.name in RAW or schema.name in VIDEO

    def _error(self, cam: CameraSample, t: int, why: str) -> None:
        cam.errors += 1
        if not cam.first_error:
            cam.first_error, cam.first_error_ns = why, t

    def _keep(
        self, cam: CameraSample, t: int, gray: npt.NDArray[Any], full: tuple[int, int]
    ) -> None:
        cam.size = cam.size or full
        cam.sample_ns.append(t)
        cam.gray.append(gray)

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
        if schema.name in VIDEO:
            video = self._video.get(channel.id)
            if video is None:
                video = self._video[channel.id] = _Video(cam)
            for t, a, b in zip(times, starts, stops, strict=True):
                try:
                    msg = decoder(batch.data[a:b])
                    fmt = str(_get(msg, "format"))
                    if video.decoder is None and fmt.strip().lower() not in CODECS:
                        # Not a broken camera: one this build does not decode.
                        self.not_scored[channel.topic] = f"video format {fmt!r} is not decoded"
                        del self.cameras[channel.topic]
                        return
                    frames = video.feed(fmt, _bytes(_get(msg, "data")), t)
                except Exception as exc:  # a bad frame fails that frame, never the camera
                    self._error(cam, t, f"{type(exc).__name__}: {exc}")
                    continue
                self._sample_video(channel.id, cam, frames)
            return
        nxt = self._next.get(channel.id, -(2**62))
        # In CDR and ROS 1 a compressed image's bytes end the message: every frame's end
        # marker can be checked without decoding it, so a cut-short frame is never missed.
        tail_check = schema.name in COMPRESSED and channel.message_encoding in ("cdr", "ros1")
        for t, a, b in zip(times, starts, stops, strict=True):
            if tail_check and not batch.data[max(a, b - 12) : b].rstrip(b"\x00").endswith(ENDS):
                self._error(cam, t, "a frame cut short (no end marker)")
                continue
            if not self._due(channel.topic, t, nxt):
                continue
            nxt = t + self.period_ns
            try:
                msg = decoder(batch.data[a:b])
                if schema.name in RAW:
                    cam.depth = cam.depth or str(_get(msg, "encoding")) in DEPTH
                    gray, full = _gray_from_raw(msg, self.size)
                else:
                    gray, full = _gray_from_bytes(_bytes(_get(msg, "data")), self.size)
            except Exception as exc:  # a bad frame fails that frame, never the camera
                self._error(cam, t, f"{type(exc).__name__}: {exc}")
                continue
            self._keep(cam, t, gray, full)
        self._next[channel.id] = nxt

    def _due(self, topic: str, t: int, nxt: int) -> bool:
        if self.windows is None:
            return t >= nxt
        return any(lo <= t <= hi for lo, hi in self.windows.get(topic, ()))

    def _sample_video(self, cid: int, cam: CameraSample, frames: list[tuple[int, Any]]) -> None:
        nxt = self._next.get(cid, -(2**62))
        for t, frame in frames:
            if not self._due(cam.topic, t, nxt):
                continue
            nxt = t + self.period_ns
            gray, full = gray_small(frame, self.size)
            self._keep(cam, t, gray, full)
        self._next[cid] = nxt

    def finish(self) -> None:
        """The frames a video decoder still holds, once the file has been read."""
        for cid, video in self._video.items():
            self._sample_video(cid, video.cam, video.flush())
        self._video.clear()


class _Video:
    """One video stream's decoder and the log times of the frames fed to it."""

    def __init__(self, cam: CameraSample) -> None:
        self.cam = cam
        self.decoder: VideoDecoder | None = None
        self.times: list[int] = []

    def feed(self, fmt: str, data: bytes, t: int) -> list[tuple[int, Any]]:
        if self.decoder is None:
            if not is_keyframe(fmt, data) and codec_of(fmt) in ("h264", "hevc"):
                # A recording that began mid-stream: nothing decodes before the first
                # keyframe, and that is no damage.
                self.cam.before_keyframe += 1
                return []
            self.decoder = VideoDecoder(fmt)
        elif fmt != self.decoder.format:
            raise VideoError(f"the stream changed format from {self.decoder.format} to {fmt}")
        self.times.append(t)
        out = self.decoder.feed(data, len(self.times) - 1)
        return [(self.times[i], frame) for i, frame in out]

    def flush(self) -> list[tuple[int, Any]]:
        if self.decoder is None:
            return []
        return [(self.times[i], frame) for i, frame in self.decoder.flush()]


def resample(
    path: Path,
    limits: Limits,
    cameras: dict[str, CameraSample],
    windows: dict[str, list[tuple[int, int]]],
    size: int = SAMPLE_SIZE,
) -> int:
    """Decode every frame inside `windows` (log times per topic) and merge them into the
    cameras' samples: a flagged stretch's edges at the frame, not at the sampling period.
    Only the chunks around the windows are read; a video stream is read (and decoded) from
    its start, since its frames need the keyframes before them. Returns the frames added."""
    windows = {t: w for t, w in windows.items() if w and t in cameras}
    if not windows:
        return 0
    sampler = CameraSampler(windows, size=size)
    sampler.windows = windows
    lo = min(a for w in windows.values() for a, _ in w)
    hi = max(b for w in windows.values() for _, b in w)
    if any(cameras[t].schema in VIDEO for t in windows):
        lo = -(2**63)

    def on_batch(channel: ChannelInfo, schema: SchemaInfo | None, batch: Batch) -> None:
        if channel.topic in sampler.not_scored:
            return
        try:
            decoder = channel_decoder(Pending(channel, schema))
        except DecodeError as exc:
            sampler.not_scored[channel.topic] = str(exc)
            return
        sampler.on_batch(channel, schema, batch, decoder)

    try:
        with open(path, "rb") as f:
            read_messages(f, limits, sampler.wants, on_batch, between=(lo, hi))
        sampler.finish()
    except Exception:  # the file was read once already: a refinement that fails adds nothing
        return 0
    added = 0
    for topic, dense in sampler.cameras.items():
        cam = cameras[topic]
        have = set(cam.sample_ns)
        merged = list(zip(cam.sample_ns, cam.gray, strict=True))
        for t, g in zip(dense.sample_ns, dense.gray, strict=True):
            if t not in have:
                merged.append((t, g))
                have.add(t)
                added += 1
        merged.sort(key=lambda tg: tg[0])
        cam.sample_ns = [t for t, _ in merged]
        cam.gray = [g for _, g in merged]
    return added

"""Camera frames out of an MCAP file, as encoded images (JPEG/PNG bytes), through the same
reader as the low-dimensional streams.

Compressed images (`sensor_msgs/CompressedImage` in ROS 2 and ROS 1, `foxglove.CompressedImage`
in JSON, protobuf or CDR) keep their recorded bytes; raw images (`sensor_msgs/Image`,
`foxglove.RawImage`: rgb8, bgr8, rgba8, bgra8, mono8) are encoded as PNG. A frame that does not
decode (truncated JPEG, an unknown encoding) is counted, not fatal: the camera carries on.
Depth encodings (16UC1, 32FC1, mono16) and video (`foxglove.CompressedVideo`) are reported as
not exported.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from winnow_client.export.source import check_encoded

from service.mcapio.decode import DecodeError, Pending, channel_decoder
from service.mcapio.format import FormatError
from service.mcapio.reader import Batch, ChannelInfo, Limits, SchemaInfo, read_messages

COMPRESSED = {
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/CompressedImage",
    "foxglove.CompressedImage",
    "foxglove_msgs/msg/CompressedImage",
}
RAW = {
    "sensor_msgs/msg/Image",
    "sensor_msgs/Image",
    "foxglove.RawImage",
    "foxglove_msgs/msg/RawImage",
}
VIDEO = {"foxglove.CompressedVideo", "foxglove_msgs/msg/CompressedVideo"}
CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8UC1": 1, "8UC3": 3}


@dataclass
class CameraFrames:
    topic: str
    schema: str
    times_ns: npt.NDArray[np.int64]
    frames: list[bytes]
    errors: int = 0
    first_error: str = ""


@dataclass
class Cameras:
    cameras: dict[str, CameraFrames] = field(default_factory=dict)
    not_exported: dict[str, str] = field(default_factory=dict)  # topic -> why


def is_image_schema(name: str) -> bool:
    return name in COMPRESSED or name in RAW or name in VIDEO


def _get(msg: Any, key: str) -> Any:
    return msg[key] if isinstance(msg, dict) else getattr(msg, key)


def _bytes(value: Any) -> bytes:
    if isinstance(value, str):  # foxglove JSON: base64
        return base64.b64decode(value)
    return bytes(value)


def _png(pixels: npt.NDArray[np.uint8]) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(pixels).save(out, "PNG", compress_level=1)
    return out.getvalue()


def raw_pixels(msg: Any) -> npt.NDArray[np.uint8]:
    encoding = str(_get(msg, "encoding"))
    channels = CHANNELS.get(encoding)
    if channels is None:
        raise ValueError(f"image encoding {encoding!r} is not exported (8-bit colour or mono)")
    h, w, step = int(_get(msg, "height")), int(_get(msg, "width")), int(_get(msg, "step"))
    data = np.frombuffer(_bytes(_get(msg, "data")), dtype=np.uint8)
    if data.size < h * step or step < w * channels:
        raise ValueError(f"{data.size} bytes for a {w}x{h} {encoding} image with step {step}")
    img = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if encoding.startswith("bgr"):
        img = img[:, :, [2, 1, 0]]
    if channels == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


def frame_bytes(schema: str, msg: Any) -> bytes:
    """One message as JPEG/PNG bytes; ValueError when it is not an image we can carry."""
    if schema in RAW:
        return _png(raw_pixels(msg))
    return check_encoded(_bytes(_get(msg, "data")))


class _Collector:
    def __init__(self, topics: Iterable[str] | None, between: tuple[int, int] | None) -> None:
        self.topics = set(topics) if topics is not None else None
        self.pending: dict[int, Pending] = {}
        self.between = between

    def wanted(self, channel: ChannelInfo, schema: SchemaInfo | None) -> bool:
        return self.topics is None or channel.topic in self.topics

    def on_batch(self, channel: ChannelInfo, schema: SchemaInfo | None, batch: Batch) -> None:
        if schema is None or not is_image_schema(schema.name):
            return
        p = self.pending.get(channel.id)
        if p is None:
            p = self.pending[channel.id] = Pending(channel, schema)
        p.batches.append(batch)


def read_cameras(
    path: Path,
    limits: Limits,
    topics: Iterable[str] | None = None,
    between: tuple[int, int] | None = None,
) -> Cameras:
    """Every image topic of the file (or those of `topics`), frames in log-time order; with
    `between`, only frames in that span of log times (the others' chunks are skipped)."""
    collector = _Collector(topics, between)
    try:
        with open(path, "rb") as f:
            read_messages(f, limits, collector.wanted, collector.on_batch, between=between)
    except FormatError as exc:
        raise DecodeError(f"malformed MCAP: {exc}") from None
    out = Cameras()
    for p in sorted(collector.pending.values(), key=lambda p: p.channel.topic):
        topic, schema = p.channel.topic, p.schema.name if p.schema else ""
        if schema in VIDEO:
            out.not_exported[topic] = f"{schema} (video) frames are not exported yet"
            continue
        decoder = channel_decoder(p)
        cam = out.cameras.get(topic) or CameraFrames(topic, schema, np.empty(0, np.int64), [])
        times: list[int] = []
        for t, payload in zip(p.times().tolist(), p.payloads(), strict=True):
            span = collector.between
            if span is not None and not span[0] <= t <= span[1]:
                continue
            try:
                cam.frames.append(frame_bytes(schema, decoder(payload)))
                times.append(t)
            except Exception as exc:  # one bad frame fails that frame, never the camera
                cam.errors += 1
                cam.first_error = cam.first_error or f"{type(exc).__name__}: {exc}"
        cam.times_ns = np.concatenate([cam.times_ns, np.asarray(times, dtype=np.int64)])
        out.cameras[topic] = cam
    for cam in out.cameras.values():
        order = np.argsort(cam.times_ns, kind="stable")
        cam.times_ns = cam.times_ns[order]
        cam.frames = [cam.frames[i] for i in order.tolist()]
    for topic in list(out.cameras):
        cam = out.cameras[topic]
        if not cam.frames and cam.errors:
            out.not_exported[topic] = f"no frame decodes ({cam.first_error})"
            del out.cameras[topic]
    return out

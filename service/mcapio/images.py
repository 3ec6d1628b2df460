"""Camera frames out of an MCAP file, as encoded images (JPEG/PNG bytes), through the same
reader as the low-dimensional streams.

Compressed images (`sensor_msgs/CompressedImage` in ROS 2 and ROS 1, `foxglove.CompressedImage`
in JSON, protobuf or CDR) keep their recorded bytes; raw images (`sensor_msgs/Image`,
`foxglove.RawImage`: rgb8, bgr8, rgba8, bgra8, mono8, mono16) are encoded as PNG. A frame that
does not decode (truncated JPEG, an unknown encoding) is counted, not fatal: the camera carries
on. Depth images (16UC1 millimetres, 32FC1 metres) and video (`foxglove.CompressedVideo`) are
reported as not exported; `frame_near` still shows them (a depth map as a grey picture, near
bright; a video frame decoded from its keyframe).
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
DEPTH = {"16UC1", "32FC1"}  # REP 118: millimetres in uint16, metres in float32; 0 or NaN: none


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


def _rows(msg: Any, itemsize: int) -> tuple[npt.NDArray[np.uint8], int, int]:
    """The image's rows as bytes (row padding cut off), its width and height."""
    h, w, step = int(_get(msg, "height")), int(_get(msg, "width")), int(_get(msg, "step"))
    data = np.frombuffer(_bytes(_get(msg, "data")), dtype=np.uint8)
    if data.size < h * step or step < w * itemsize:
        raise ValueError(f"{data.size} bytes for a {w}x{h} image with step {step}")
    return data[: h * step].reshape(h, step)[:, : w * itemsize], w, h


def _words(msg: Any, dtype: str) -> npt.NDArray[Any]:
    rows, w, h = _rows(msg, np.dtype(dtype).itemsize)
    order = ">" if int(_get(msg, "is_bigendian") or 0) else "<"
    return np.ascontiguousarray(rows).view(np.dtype(order + dtype)).reshape(h, w)


def depth_meters(msg: Any) -> npt.NDArray[np.float32]:
    """A depth image in metres, NaN where the sensor had no return (0, NaN or ±inf)."""
    encoding = str(_get(msg, "encoding"))
    if encoding == "16UC1":
        mm = _words(msg, "u2").astype(np.float32)
        return np.where(mm > 0, mm / 1000.0, np.nan).astype(np.float32)
    if encoding == "32FC1":
        m = _words(msg, "f4").astype(np.float32)
        return np.where(np.isfinite(m) & (m > 0), m, np.nan).astype(np.float32)
    raise ValueError(f"image encoding {encoding!r} is not a depth encoding")


def depth_picture(meters: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.uint8]:
    """A depth map to look at: near is bright, no return is black, the 2nd to 98th
    percentile of the valid depths spans the grey levels."""
    ok = np.isfinite(meters)
    out = np.zeros(meters.shape, dtype=np.uint8)
    if ok.any():
        lo, hi = np.percentile(meters[ok], [2, 98])
        scaled = 1.0 - (meters[ok] - lo) / max(float(hi - lo), 1e-6)
        out[ok] = np.clip(40 + 215 * scaled, 40, 255).astype(np.uint8)
    return np.repeat(out[:, :, None], 3, axis=2)


def raw_pixels(msg: Any) -> npt.NDArray[np.uint8]:
    encoding = str(_get(msg, "encoding"))
    if encoding == "mono16":  # 16-bit intensity (an infrared camera): the high byte
        return np.repeat((_words(msg, "u2") >> 8).astype(np.uint8)[:, :, None], 3, axis=2)
    channels = CHANNELS.get(encoding)
    if channels is None:
        raise ValueError(f"image encoding {encoding!r} is not exported (8-bit colour or mono)")
    rows, w, h = _rows(msg, channels)
    img = rows.reshape(h, w, channels)
    if encoding.startswith("bgr"):
        img = img[:, :, [2, 1, 0]]
    if channels == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


def frame_bytes(schema: str, msg: Any, preview: bool = False) -> bytes:
    """One message as JPEG/PNG bytes; ValueError when it is not an image we can carry. With
    `preview`, a depth image becomes a picture of it (for the eye, not for training)."""
    if schema in RAW:
        if preview and str(_get(msg, "encoding")) in DEPTH:
            return _png(depth_picture(depth_meters(msg)))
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


def _collect(
    path: Path, limits: Limits, topics: Iterable[str] | None, between: tuple[int, int] | None
) -> _Collector:
    collector = _Collector(topics, between)
    try:
        with open(path, "rb") as f:
            read_messages(f, limits, collector.wanted, collector.on_batch, between=between)
    except FormatError as exc:
        raise DecodeError(f"malformed MCAP: {exc}") from None
    return collector


def read_cameras(
    path: Path,
    limits: Limits,
    topics: Iterable[str] | None = None,
    between: tuple[int, int] | None = None,
    preview: bool = False,
) -> Cameras:
    """Every image topic of the file (or those of `topics`), frames in log-time order; with
    `between`, only frames in that span of log times (the others' chunks are skipped)."""
    collector = _collect(path, limits, topics, between)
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
                cam.frames.append(frame_bytes(schema, decoder(payload), preview))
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


class NoFrame(LookupError):
    pass


def _video_near(path: Path, limits: Limits, topic: str, target_ns: int, upto: int) -> Frame:
    from service.mcapio.video import VideoError, decode_near

    # Decoding starts at a keyframe, which may lie anywhere before: every chunk up to the
    # frame is read (a video stream is small next to its decoded frames).
    pending = _collect(path, limits, [topic], (-(2**63), upto)).pending.values()
    times: list[int] = []
    payloads: list[bytes] = []
    fmt = ""
    for p in pending:
        decoder = channel_decoder(p)
        for t, payload in zip(p.times().tolist(), p.payloads(), strict=True):
            if t > upto:
                continue
            msg = decoder(payload)
            fmt = fmt or str(_get(msg, "format"))
            times.append(t)
            payloads.append(_bytes(_get(msg, "data")))
    order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
    ordered = np.asarray(times, dtype=np.int64)[order]
    try:
        pixels, frame_ns = decode_near(fmt, ordered, [payloads[i] for i in order], target_ns)
    except VideoError as exc:
        raise NoFrame(str(exc)) from None
    return Frame(_png(pixels), frame_ns)


@dataclass(frozen=True)
class Frame:
    data: bytes  # JPEG or PNG
    frame_ns: int


def frame_near(path: Path, limits: Limits, topic: str, target_ns: int, window_ns: int) -> Frame:
    """The frame of `topic` nearest a log time, as JPEG/PNG bytes (depth maps as pictures,
    video decoded): chunks within `window_ns` of it are read first, the whole topic only when
    nothing is there. NoFrame says why there is none."""
    span = (target_ns - window_ns, target_ns + window_ns)
    collector = _collect(path, limits, [topic], span)
    if any(p.schema is not None and p.schema.name in VIDEO for p in collector.pending.values()):
        return _video_near(path, limits, topic, target_ns, span[1])
    cams = read_cameras(path, limits, [topic], span, preview=True)
    if topic not in cams.cameras and topic not in cams.not_exported:
        cams = read_cameras(path, limits, [topic], preview=True)
    cam = cams.cameras.get(topic)
    if cam is None or not cam.frames:
        raise NoFrame(cams.not_exported.get(topic, "no image frames on that topic"))
    i = int(abs(cam.times_ns - target_ns).argmin())
    return Frame(cam.frames[i], int(cam.times_ns[i]))

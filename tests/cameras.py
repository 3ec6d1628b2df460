"""Camera episodes shaped like real recorders' files: ROS 2 `sensor_msgs/msg/CompressedImage`
(JPEG, as image_transport's compressed plugin publishes it) and `sensor_msgs/msg/Image` (rgb8 /
bgr8 / mono8 raw frames) written by mcap_ros2's writer beside JointState actions and states,
and `foxglove.CompressedImage` in JSON (base64 data) beside JSON actions."""

from __future__ import annotations

import base64
import io
import json
from typing import Any

import numpy as np

from tests.realistic import DT, MSGDEFS, T0, _stamp, ros2_message


def scene(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Frame i of a moving gradient: every frame differs, so a wrong frame is visible."""
    y, x = np.mgrid[0:h, 0:w]
    r = (x * 4 + i * 3) % 256
    g = (y * 5 + i * 2) % 256
    b = np.full_like(r, (i * 11) % 256)
    return np.stack([r, g, b], axis=2).astype(np.uint8)


_TEXTURE = np.random.default_rng(7).integers(0, 256, (96, 128, 3)).astype(np.uint8)


def textured(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Frame i of a sharp random texture panning by a pixel a frame (a busy, in-focus scene)."""
    out: np.ndarray = np.roll(_TEXTURE, i, axis=1)[:h, :w].copy()
    return out


def blurred(pixels: np.ndarray, k: int = 7) -> np.ndarray:
    """A box blur: a smeared lens."""
    pad = np.pad(pixels.astype(np.float64), ((k, k), (k, k), (0, 0)), mode="edge")
    c = pad.cumsum(0).cumsum(1)
    h, w = pixels.shape[:2]
    s = c[k : k + h, k : k + w] - c[:h, k : k + w] - c[k : k + h, :w] + c[:h, :w]
    out: np.ndarray = np.clip(s / (k * k), 0, 255).astype(np.uint8)
    return out


def jpeg(pixels: np.ndarray, quality: int = 90) -> bytes:
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(pixels).save(out, "JPEG", quality=quality)
    return out.getvalue()


def _raw(pixels: np.ndarray, encoding: str, i: int) -> dict[str, Any]:
    if encoding == "bgr8":
        pixels = pixels[:, :, ::-1]
    if encoding == "mono8":
        pixels = pixels[:, :, 1:2]
    h, w, c = pixels.shape
    step = w * c + 4  # padded rows, as many drivers align them
    rows = np.zeros((h, step), np.uint8)
    rows[:, : w * c] = pixels.reshape(h, w * c)
    return {
        "header": _stamp(i),
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": step,
        "data": rows.tobytes(),
    }


def ros2_camera_episode(
    actions: np.ndarray,
    states: np.ndarray,
    *,
    camera: str = "compressed",  # or a raw encoding: rgb8, bgr8, mono8
    camera_every: int = 1,  # a frame every k action steps (2 = a 25 Hz camera at 50 Hz)
    corrupt: tuple[int, ...] = (),  # frames whose JPEG is cut short
    metadata: dict[str, str] | None = None,
    frame: Any = None,  # step -> pixels (default: `scene`); None from it drops that frame
) -> tuple[bytes, dict[int, bytes]]:
    """(the file, frame log time -> the encoded bytes a reader should get back)."""
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    joint = w.register_msgdef("sensor_msgs/msg/JointState", MSGDEFS["sensor_msgs/msg/JointState"])
    name = "sensor_msgs/msg/CompressedImage" if camera == "compressed" else "sensor_msgs/msg/Image"
    cam = w.register_msgdef(name, MSGDEFS[name])
    topic = "/camera/wrist/image_raw" + ("/compressed" if camera == "compressed" else "")
    frames: dict[int, bytes] = {}
    for i in range(len(actions)):
        t = T0 + i * DT
        for topic_, rows in (("/action", actions), ("/observation/state", states)):
            msg_ = ros2_message("sensor_msgs/msg/JointState", rows[i], i)
            w.write_message(topic_, joint, msg_, log_time=t, publish_time=t)
        if i % camera_every:
            continue
        pixels = (frame or scene)(i)
        if pixels is None:  # a dropped frame
            continue
        if camera == "compressed":
            data = jpeg(pixels)
            if i in corrupt:
                data = data[: len(data) // 3]
            else:
                frames[t] = data
            msg: dict[str, Any] = {
                "header": _stamp(i),
                "format": "rgb8; jpeg compressed bgr8",
                "data": data,
            }
        else:
            msg = _raw(pixels, camera, i)
            frames[t] = (
                pixels.tobytes()
                if camera != "mono8"
                else np.repeat(pixels[:, :, 1:2], 3, 2).tobytes()
            )
        w.write_message(topic, cam, msg, log_time=t, publish_time=t)
    w.add_metadata("episode", metadata or {"dataset": "cams", "task": "pick the cube"})
    w.finish()
    return buf.getvalue(), frames


def foxglove_json_camera_episode(actions: np.ndarray, task: str = "wipe") -> bytes:
    """JSON actions and a `foxglove.CompressedImage` camera in JSON, as Foxglove's SDKs log."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="foxglove-sdk")
    act = w.register_schema("winnow.Action", "jsonschema", b"{}")
    img = w.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
    ca = w.register_channel("/action", "json", act)
    ci = w.register_channel("/camera/front", "json", img)
    for i, row in enumerate(actions):
        t = T0 + i * DT
        w.add_message(ca, t, json.dumps({"data": [float(x) for x in row]}).encode(), t)
        body = {
            "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
            "frame_id": "front",
            "format": "jpeg",
            "data": base64.b64encode(jpeg(scene(i))).decode(),
        }
        w.add_message(ci, t, json.dumps(body).encode(), t)
    w.add_metadata("episode", {"dataset": "fox", "task": task})
    w.finish()
    return buf.getvalue()

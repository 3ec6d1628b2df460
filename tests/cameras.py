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

from tests.realistic import DT, MSGDEFS, SEP, T0, TIME, _stamp, ros2_message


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
    if encoding == "mono16":  # an infrared camera's 16-bit intensity, little-endian
        pixels = (
            (pixels[:, :, 1:2].astype("<u2") * 257).view(np.uint8).reshape(*pixels.shape[:2], 2)
        )
    h, w, c = pixels.shape
    step = w * c + 4  # padded rows, as many drivers align them
    rows = np.zeros((h, step), np.uint8)
    rows[:, : w * c] = pixels.reshape(h, w * c)
    return _image(i, h, w, encoding, step, rows.tobytes())


def _image(i: int, h: int, w: int, encoding: str, step: int, data: bytes) -> dict[str, Any]:
    """A sensor_msgs/Image as a driver fills it (little-endian)."""
    return {
        "header": _stamp(i),
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": step,
        "data": data,
    }


def ros2_camera_episode(
    actions: np.ndarray,
    states: np.ndarray,
    *,
    camera: str = "compressed",  # or a raw encoding: rgb8, bgr8, mono8, mono16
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
                np.repeat(pixels[:, :, 1:2], 3, 2).tobytes()
                if camera.startswith("mono")
                else pixels.tobytes()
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


# -- depth images, video and protobuf images, as their real writers lay them out -------------

FOXGLOVE_ROS2 = {
    # foxglove_msgs (ROS 2), as `ros2 bag record` stores the definition.
    "foxglove_msgs/msg/CompressedVideo": "builtin_interfaces/Time timestamp\nstring frame_id\n"
    "uint8[] data\nstring format\n" + SEP + TIME,
}
# foxglove/schemas' .proto field numbers.
PROTO_FIELDS = {
    "CompressedImage": (("timestamp", 1), ("frame_id", 4), ("data", 2), ("format", 3)),
    "CompressedVideo": (("timestamp", 1), ("frame_id", 2), ("data", 3), ("format", 4)),
}


def depth_image(meters: np.ndarray, encoding: str, i: int) -> dict[str, Any]:
    """A depth frame as a RealSense / ZED ROS 2 driver publishes it: 16UC1 in millimetres
    (0: no return) or 32FC1 in metres (NaN: no return)."""
    h, w = meters.shape
    if encoding == "16UC1":
        data = np.nan_to_num(meters * 1000.0, nan=0.0).round().astype("<u2").tobytes()
        step = w * 2
    else:
        data = meters.astype("<f4").tobytes()
        step = w * 4
    return _image(i, h, w, encoding, step, data)


def depth_scene(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Frame i of a depth camera over a table (metres), with sensor noise and a few holes."""
    rng = np.random.default_rng(i)
    y, x = np.mgrid[0:h, 0:w]
    d = 0.6 + 0.004 * y + 0.05 * np.sin((x + i) / 7.0) + rng.normal(0, 0.002, (h, w))
    d[rng.random((h, w)) < 0.05] = np.nan
    out: np.ndarray = d.astype(np.float32)
    return out


def ros2_depth_episode(
    actions: np.ndarray, states: np.ndarray, encoding: str, frame: Any = depth_scene
) -> bytes:
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    joint = w.register_msgdef("sensor_msgs/msg/JointState", MSGDEFS["sensor_msgs/msg/JointState"])
    cam = w.register_msgdef("sensor_msgs/msg/Image", MSGDEFS["sensor_msgs/msg/Image"])
    for i in range(len(actions)):
        t = T0 + i * DT
        for topic, rows in (("/action", actions), ("/observation/state", states)):
            w.write_message(
                topic, joint, ros2_message("sensor_msgs/msg/JointState", rows[i], i), t, t
            )
        if i % 2 == 0 and (meters := frame(i)) is not None:  # a 25 Hz depth camera
            w.write_message(
                "/camera/depth/image_rect_raw", cam, depth_image(meters, encoding, i), t, t
            )
    w.add_metadata("episode", {"dataset": "depth", "task": "pick the cube"})
    w.finish()
    return buf.getvalue()


def encode_video(
    frames: list[np.ndarray | None], codec: str = "h264", gop: int = 25
) -> list[bytes]:
    """Each frame's packets, as an encoder feeding foxglove.CompressedVideo writes them: Annex
    B, one frame per message, no B-frames (Foxglove's schema does not allow them), a keyframe
    every `gop` frames carrying its parameter sets. A None frame is a dropped one (b"")."""
    import fractions

    import av

    first = next(f for f in frames if f is not None)
    h, w = first.shape[:2]
    ctx: Any = av.CodecContext.create({"h264": "libx264", "h265": "libx265"}[codec], "w")
    ctx.width, ctx.height, ctx.pix_fmt = w, h, "yuv420p"
    ctx.time_base = fractions.Fraction(1, 25)
    ctx.gop_size = gop
    options = {"preset": "ultrafast", "tune": "zerolatency", "crf": "12"}
    if codec == "h265":
        options["x265-params"] = "log-level=none"
    ctx.options = options
    out: list[bytes] = []
    for i, pixels in enumerate(frames):
        if pixels is None:
            out.append(b"")
            continue
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(pixels), format="rgb24")
        vf.pts = i
        out.append(b"".join(bytes(p) for p in ctx.encode(vf)))
    ctx.encode(None)
    return out


def _proto_class(name: str) -> Any:
    """foxglove.<name> built from a FileDescriptorSet like the one Foxglove's SDK writes into
    the MCAP schema (the message's file and google/protobuf/timestamp.proto)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"foxglove/{name}.proto",
        package="foxglove",
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )
    msg = fdp.message_type.add(name=name)
    F = descriptor_pb2.FieldDescriptorProto
    kinds = {"timestamp": F.TYPE_MESSAGE, "frame_id": F.TYPE_STRING, "data": F.TYPE_BYTES}
    for field, number in PROTO_FIELDS[name]:
        f = msg.field.add(name=field, number=number, label=F.LABEL_OPTIONAL)
        f.type = kinds.get(field, F.TYPE_STRING)
        if field == "timestamp":
            f.type_name = ".google.protobuf.Timestamp"
    pool = descriptor_pool.DescriptorPool()
    pool.Add(ts)
    pool.Add(fdp)
    fds = descriptor_pb2.FileDescriptorSet(file=[ts, fdp])
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(f"foxglove.{name}"))
    return cls, fds.SerializeToString()


def foxglove_camera_episode(
    actions: np.ndarray,
    *,
    kind: str = "video",  # or "image" (foxglove.CompressedImage, JPEG)
    encoding: str = "protobuf",  # "protobuf", "json" or "ros2" (video only)
    codec: str = "h264",
    frame: Any = None,  # step -> pixels (default: `scene`); None drops the frame
    every: int = 2,  # a camera frame every k action steps
    gop: int = 25,
    topic: str = "/camera/front",
) -> bytes:
    """JSON actions (as Foxglove's SDK logs a custom type) and a Foxglove camera topic; in
    "ros2", JointState actions and foxglove_msgs' CompressedVideo, by mcap_ros2's writer."""
    from mcap.writer import Writer

    steps = range(0, len(actions), every)
    pictures = [(frame or scene)(i) for i in steps]
    packets = encode_video(pictures, codec, gop) if kind == "video" else []
    name = "CompressedVideo" if kind == "video" else "CompressedImage"
    if encoding == "ros2":
        return _ros2_video_episode(actions, dict(zip(steps, packets, strict=True)), codec, topic)
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="foxglove-sdk")
    ca = w.register_channel(
        "/action", "json", w.register_schema("winnow.Action", "jsonschema", b"{}")
    )
    if encoding == "protobuf":
        cls, fds = _proto_class(name)
        schema = w.register_schema(f"foxglove.{name}", "protobuf", fds)
    else:
        schema = w.register_schema(f"foxglove.{name}", "jsonschema", b"{}")
    cc = w.register_channel(topic, encoding, schema)
    by_step = dict(zip(steps, range(len(pictures)), strict=True))
    for i, row in enumerate(actions):
        t = T0 + i * DT
        w.add_message(ca, t, json.dumps({"data": [float(x) for x in row]}).encode(), t)
        k = by_step.get(i)
        if k is None or pictures[k] is None:
            continue
        data = packets[k] if kind == "video" else jpeg(pictures[k])
        fmt = codec if kind == "video" else "jpeg"
        if encoding == "protobuf":
            msg = cls(frame_id="front", data=data, format=fmt)
            msg.timestamp.FromNanoseconds(t)
            payload = msg.SerializeToString()
        else:
            stamp = {"sec": t // 10**9, "nsec": t % 10**9}
            body = {"timestamp": stamp, "frame_id": "front", "format": fmt}
            payload = json.dumps(body | {"data": base64.b64encode(data).decode()}).encode()
        w.add_message(cc, t, payload, t)
    w.add_metadata("episode", {"dataset": "fox", "task": "wipe"})
    w.finish()
    return buf.getvalue()


def _ros2_video_episode(
    actions: np.ndarray, packets: dict[int, bytes], codec: str, topic: str
) -> bytes:
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    joint = w.register_msgdef("sensor_msgs/msg/JointState", MSGDEFS["sensor_msgs/msg/JointState"])
    name = "foxglove_msgs/msg/CompressedVideo"
    video = w.register_msgdef(name, FOXGLOVE_ROS2[name])
    for i, row in enumerate(actions):
        t = T0 + i * DT
        w.write_message("/action", joint, ros2_message("sensor_msgs/msg/JointState", row, i), t, t)
        data = packets.get(i)
        if data:
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            msg = {"timestamp": stamp, "frame_id": "front", "data": data, "format": codec}
            w.write_message(topic, video, msg, t, t)
    w.add_metadata("episode", {"dataset": "fox", "task": "wipe"})
    w.finish()
    return buf.getvalue()


ROS1_HEADER = "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
ROS1_CAMERAS = {
    "sensor_msgs/CompressedImage": "Header header\nstring format\nuint8[] data\n"
    + SEP
    + ROS1_HEADER,
    "sensor_msgs/Image": "Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + SEP + ROS1_HEADER,
}


def ros1_camera_episode(
    actions: np.ndarray, *, camera: str = "compressed", frame: Any = None
) -> bytes:
    """A rosbag-converted ROS 1 file (rosbag2mcap): JointState actions and a camera, either
    sensor_msgs/CompressedImage (JPEG) or a sensor_msgs/Image depth frame (16UC1), at 25 Hz."""
    import struct

    from mcap.writer import Writer

    from tests.realistic import ROS1_JOINT_STATE, _ros1_string, ros1_joint_state

    def blob(b: bytes) -> bytes:
        return struct.pack("<I", len(b)) + b

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros1", library="rosbag2mcap")
    js = w.register_schema("sensor_msgs/JointState", "ros1msg", ROS1_JOINT_STATE.encode())
    act = w.register_channel("/action", "ros1", js)
    name = "sensor_msgs/CompressedImage" if camera == "compressed" else "sensor_msgs/Image"
    img = w.register_schema(name, "ros1msg", ROS1_CAMERAS[name].encode())
    topic = "/usb_cam/image_raw" + ("/compressed" if camera == "compressed" else "")
    cam = w.register_channel(topic, "ros1", img)
    for i, row in enumerate(actions):
        t = T0 + i * DT
        w.add_message(act, t, ros1_joint_state(row, i), t, sequence=i)
        if i % 2:
            continue
        pixels = (frame or (scene if camera == "compressed" else depth_scene))(i)
        if pixels is None:
            continue
        head = struct.pack("<III", i, t // 10**9, t % 10**9) + _ros1_string("camera")
        if camera == "compressed":
            body = _ros1_string("jpeg") + blob(jpeg(pixels))
        else:
            msg = depth_image(pixels, "16UC1", i)
            body = struct.pack("<II", msg["height"], msg["width"]) + _ros1_string("16UC1")
            body += struct.pack("<BI", 0, msg["step"]) + blob(msg["data"])
        w.add_message(cam, t, head + body, t, sequence=i)
    w.add_metadata("episode", {"dataset": "ros1cams", "task": "pick"})
    w.finish()
    return buf.getvalue()


def foxglove_raw_image_episode(actions: np.ndarray, frame: Any = None) -> bytes:
    """foxglove.RawImage in JSON (base64 data), rgb8, as Foxglove's SDK logs it."""
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="foxglove-sdk")
    act = w.register_channel("/action", "json", w.register_schema("a", "jsonschema", b"{}"))
    raw = w.register_channel(
        "/camera/raw", "json", w.register_schema("foxglove.RawImage", "jsonschema", b"{}")
    )
    for i, row in enumerate(actions):
        t = T0 + i * DT
        w.add_message(act, t, json.dumps({"data": [float(x) for x in row]}).encode(), t)
        if i % 2:
            continue
        pixels = (frame or scene)(i)
        h, wd = pixels.shape[:2]
        body = {
            "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
            "frame_id": "cam",
            "width": wd,
            "height": h,
            "encoding": "rgb8",
            "step": wd * 3,
            "data": base64.b64encode(np.ascontiguousarray(pixels).tobytes()).decode(),
        }
        w.add_message(raw, t, json.dumps(body).encode(), t)
    w.finish()
    return buf.getvalue()

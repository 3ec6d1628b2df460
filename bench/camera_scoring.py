"""Camera scoring per episode: a 60 s episode with three 640×480 JPEG cameras at 30 fps (5,400
frames) beside the standard low-dimensional streams (50 Hz, 7-dim action, 14-dim state), ROS 2,
zstd. Winnow's scoring pass (the adapter decoding the mapped streams and sampling the cameras,
then the core and camera scorers) next to the baseline a user would write: the mcap library's
reader and ROS 2 decoder, every frame decoded at full size with Pillow. Each runs in a fresh
process, timed inside it, with its peak RSS (VmHWM).

With `--video` the cameras are `foxglove_msgs/msg/CompressedVideo` H.264 streams (x264, a
keyframe a second) instead, and the baseline decodes every frame with PyAV into RGB arrays.

    .venv/bin/python bench/camera_scoring.py [--seconds 60] [--repeat 3] [--video]
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CAMERAS = ("/cam/wrist/image_raw/compressed", "/cam/left/image_raw/compressed",
           "/cam/right/image_raw/compressed")  # fmt: skip

WINNOW = """
import sys, time
from pathlib import Path
from service.mcapio.cameras import CameraSampler
from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.scoring.registry import Context, builtin_scorers
from service.scoring.policy import Policy
path = Path(sys.argv[1])
mapping = {"action": TopicMapping("/action"), "observation": TopicMapping("/observation/state")}
best = 1e9
for _ in range(int(sys.argv[2])):
    t = time.perf_counter()
    d = decode_episode(path, mapping, Limits(1 << 30, 1 << 30), cameras=CameraSampler())
    ctx = Context("e", "t", True, Policy())
    flags = [f.reason for s in builtin_scorers() for f in s.score(d, ctx).flags]
    best = min(best, time.perf_counter() - t)
print(best, sum(len(c.gray) for c in d.cameras.values()), sorted(set(flags)))
"""

PILLOW = """
import io, sys, time
import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image
best = 1e9
for _ in range(int(sys.argv[2])):
    t = time.perf_counter()
    frames = 0
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, _m, msg in reader.iter_decoded_messages():
            if ch.topic.endswith("compressed"):
                np.asarray(Image.open(io.BytesIO(bytes(msg.data))).convert("RGB"))
                frames += 1
    best = min(best, time.perf_counter() - t)
print(best, frames, [])
"""

PYAV = """
import sys, time
import av
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
best = 1e9
for _ in range(int(sys.argv[2])):
    t = time.perf_counter()
    frames = 0
    decoders = {}
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, _m, msg in reader.iter_decoded_messages():
            if ch.topic.endswith("video"):
                if ch.topic not in decoders:
                    decoders[ch.topic] = av.CodecContext.create("h264", "r")
                for frame in decoders[ch.topic].decode(av.Packet(bytes(msg.data))):
                    frame.to_ndarray(format="rgb24")
                    frames += 1
    best = min(best, time.perf_counter() - t)
print(best, frames, [])
"""

PEAK = """
import sys
code = sys.argv[1]
sys.argv = sys.argv[1:]
exec(compile(code, "bench", "exec"))
hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM")][0].split()[1]
print("PEAK_KIB", hwm, file=sys.stderr)
"""


def episode(seconds: int, video: bool = False) -> bytes:
    from mcap_ros2.writer import Writer
    from PIL import Image

    from tests.cameras import FOXGLOVE_ROS2, encode_video
    from tests.realistic import MSGDEFS, T0, ros2_message

    rng = np.random.default_rng(0)
    # A scene with the detail of a real one (edges, shading, some sensor noise): JPEG frames of
    # ~40-60 KB, as robot cameras record them, rather than incompressible noise.
    coarse = rng.integers(0, 256, (30, 80, 3)).astype(np.uint8)
    texture = np.asarray(Image.fromarray(coarse).resize((1280, 480), Image.BICUBIC)).astype(
        np.int16
    )
    texture = np.clip(texture + rng.normal(0, 4, texture.shape), 0, 255).astype(np.uint8)
    jpegs = []
    pictures = [np.ascontiguousarray(texture[:, k * 8 : k * 8 + 640]) for k in range(30)]
    for picture in pictures:  # a second of distinct frames per camera, panning; cycled
        out = io.BytesIO()
        Image.fromarray(picture).save(out, "JPEG", quality=85)
        jpegs.append(out.getvalue())
    # One keyframe and 29 predicted frames: cycled, every second starts at a keyframe.
    packets = encode_video(list(pictures), "h264", gop=30) if video else []
    buf = io.BytesIO()
    w = Writer(buf, compression="zstd")  # type: ignore[call-arg]
    joint = w.register_msgdef("sensor_msgs/msg/JointState", MSGDEFS["sensor_msgs/msg/JointState"])
    if video:
        name = "foxglove_msgs/msg/CompressedVideo"
        cam = w.register_msgdef(name, FOXGLOVE_ROS2[name])
    else:
        cam = w.register_msgdef(
            "sensor_msgs/msg/CompressedImage", MSGDEFS["sensor_msgs/msg/CompressedImage"]
        )
    cameras = [c.replace("compressed", "video") for c in CAMERAS] if video else CAMERAS
    steps = seconds * 50
    actions = np.cumsum(rng.normal(0, 0.01, (steps, 7)), axis=0)
    states = np.cumsum(rng.normal(0, 0.01, (steps, 14)), axis=0)
    events = [(T0 + i * 20_000_000, "low", i) for i in range(steps)]
    events += [
        (T0 + int(j * 1e9 / 30) + c, cameras[c], j) for c in range(3) for j in range(seconds * 30)
    ]
    for t, what, i in sorted(events):
        if what == "low":
            w.write_message(
                "/action",
                joint,
                ros2_message("sensor_msgs/msg/JointState", actions[i], i),
                log_time=t,
                publish_time=t,
            )
            w.write_message(
                "/observation/state",
                joint,
                ros2_message("sensor_msgs/msg/JointState", states[i], i),
                log_time=t,
                publish_time=t,
            )
        elif video:
            stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
            msg = {"timestamp": stamp, "frame_id": "cam", "data": packets[i % 30], "format": "h264"}
            w.write_message(what, cam, msg, log_time=t, publish_time=t)
        else:
            msg = {
                "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "cam"},
                "format": "jpeg",
                "data": jpegs[i % 30],
            }
            w.write_message(what, cam, msg, log_time=t, publish_time=t)
    w.finish()
    return buf.getvalue()


def run(code: str, path: Path, repeat: int) -> tuple[float, int, str, float]:
    done = subprocess.run([sys.executable, "-c", PEAK, code, str(path), str(repeat)],
                          check=True, capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    seconds, frames, flags = done.stdout.strip().split(" ", 2)
    peak = next(ln for ln in done.stderr.splitlines() if ln.startswith("PEAK_KIB"))
    return float(seconds), int(frames), flags, int(peak.split()[1]) / 1024


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--video", action="store_true", help="H.264 CompressedVideo cameras")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as t:
        path = Path(t) / "cameras.mcap"
        path.write_bytes(episode(args.seconds, args.video))
        size = path.stat().st_size / 2**20
        frames = args.seconds * 30
        kind = "H.264 frames" if args.video else "JPEGs"
        print(f"episode: {args.seconds} s, 3 cameras x {frames} {kind} (640x480), {size:.0f} MiB")
        base_s, base_frames, _, base_rss = run(PYAV if args.video else PILLOW, path, args.repeat)
        who = "PyAV" if args.video else "Pillow"
        print(f"baseline, {who} decoding every frame at full size: {base_s:.2f} s "
              f"({base_frames} frames), peak RSS {base_rss:.0f} MiB")  # fmt: skip
        win_s, win_frames, flags, win_rss = run(WINNOW, path, args.repeat)
        print(f"Winnow scoring pass (decode, {win_frames} frames sampled, core and camera "
              f"scorers): {win_s:.2f} s, {base_s / win_s:.1f}x faster, peak RSS "
              f"{win_rss:.0f} MiB; flags {flags}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

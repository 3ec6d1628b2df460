"""Camera health: frames sampled in the scoring pass and judged per camera, on files written
by the real ROS 2 writer with injected defects, beside clean controls that must stay clean."""

from __future__ import annotations

import io
import tempfile
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.mcapio.cameras import CameraSampler, resample
from service.mcapio.decode import DecodedEpisode, TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.scoring.camera import CAMERA, edge_windows, judge_camera
from service.scoring.policy import Policy
from service.scoring.registry import Context, ScoreResult
from tests.cameras import (
    blurred,
    depth_scene,
    foxglove_camera_episode,
    foxglove_raw_image_episode,
    ros1_camera_episode,
    ros2_camera_episode,
    ros2_depth_episode,
    scene,
    textured,
)
from tests.conftest import Live
from tests.factory import OCTET

STEPS = 300  # 6 s at 50 Hz
LIMITS = Limits(1 << 30, 1 << 30)
MAPPING = {"action": TopicMapping("/action"), "observation": TopicMapping("/observation/state")}


def _arrays(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (
        np.cumsum(rng.normal(0, 0.02, (STEPS, 7)), axis=0),
        np.cumsum(rng.normal(0, 0.02, (STEPS, 7)), axis=0),
    )


BLACK = np.zeros((48, 64, 3), np.uint8)
WHITE = np.full((48, 64, 3), 255, np.uint8)


def _during(
    lo: int, hi: int, other: np.ndarray | None, then: Callable[[int], np.ndarray] | None = None
) -> Callable[[int], np.ndarray | None]:
    """Frames of the textured scene, with `other` (or then(i)) for steps lo..hi-1."""

    def frame(i: int) -> np.ndarray | None:
        if lo <= i < hi:
            return then(i) if then is not None else other
        return textured(i)

    return frame


DEFECTS: dict[str, tuple[Callable[[int], np.ndarray | None], str]] = {
    "clean": (textured, ""),
    "frozen": (lambda i: textured(100 if 100 <= i < 200 else i), "camera_frozen"),
    "black": (_during(150, 250, BLACK), "camera_dark"),
    "blown out": (_during(200, STEPS, WHITE), "camera_saturated"),
    "blurred": (_during(100, 200, None, lambda i: blurred(textured(i))), "camera_blurred"),
    "dropout": (lambda i: None if 120 <= i < 180 else textured(i), "camera_dropout"),
    "stops early": (lambda i: None if i >= 200 else textured(i), "camera_early_stop"),
    "starts late": (lambda i: None if i < 100 else textured(i), "camera_late_start"),
}  # fmt: skip


def _scored(data: bytes) -> tuple[DecodedEpisode, ScoreResult]:
    with tempfile.NamedTemporaryFile(suffix=".mcap") as f:
        Path(f.name).write_bytes(data)
        decoded = decode_episode(Path(f.name), MAPPING, LIMITS, cameras=CameraSampler())
        ctx = Context("e", "t", True, Policy())
        # As the worker does: the edges of a flagged stretch decoded frame by frame.
        resample(Path(f.name), LIMITS, decoded.cameras, edge_windows(decoded, ctx))
    return decoded, CAMERA.score(decoded, ctx)


def _score(data: bytes) -> set[str]:
    return {fl.reason for fl in _scored(data)[1].flags}


@pytest.mark.unit
@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_each_injected_defect_is_flagged_and_the_clean_control_is_not(defect: str) -> None:
    make, reason = DEFECTS[defect]
    actions, states = _arrays()
    data, _ = ros2_camera_episode(actions, states, frame=make)
    assert _score(data) == ({reason} if reason else set())


@pytest.mark.unit
@pytest.mark.parametrize("camera", ["rgb8", "bgr8", "mono8", "mono16"])
def test_raw_image_encodings_are_judged_too(camera: str) -> None:
    actions, states = _arrays(1)
    data, _ = ros2_camera_episode(actions, states, camera=camera, frame=textured)
    assert _score(data) == set()
    dark = lambda i: np.zeros((48, 64, 3), np.uint8) if i >= 150 else textured(i)  # noqa: E731
    data, _ = ros2_camera_episode(actions, states, camera=camera, frame=dark)
    assert _score(data) == {"camera_dark"}


def _nan_frame(i: int) -> np.ndarray:
    return np.full((48, 64), np.nan, np.float32)


@pytest.mark.unit
@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_depth_cameras_are_judged_on_holes_and_frozen_stretches(encoding: str) -> None:
    """RealSense-style depth (millimetres in 16UC1, metres in 32FC1): a real sensor's noise is
    not a frozen image, its few holes are not a bad frame; a stuck driver and a covered
    sensor are flagged. Brightness and blur rules do not apply to depth."""
    actions, states = _arrays(5)
    topic = "/camera/depth/image_rect_raw"
    decoded, result = _scored(ros2_depth_episode(actions, states, encoding))
    assert result.flags == [] and decoded.cameras[topic].depth
    assert result.metrics[f"camera:{topic}:hole_fraction"] == pytest.approx(0.05, abs=0.01)
    assert result.metrics[f"camera:{topic}:median_depth_m"] == pytest.approx(0.7, abs=0.1)
    assert f"camera:{topic}:dark_fraction" not in result.metrics
    stuck = ros2_depth_episode(
        actions, states, encoding, lambda i: depth_scene(100 if 100 <= i < 200 else i)
    )
    assert _score(stuck) == {"camera_frozen"}
    covered = ros2_depth_episode(
        actions, states, encoding, lambda i: _nan_frame(i) if 100 <= i < 200 else depth_scene(i)
    )
    _, result = _scored(covered)
    (flag,) = result.flags
    assert flag.reason == "camera_depth_holes"
    # At the frame: the first bad frame at 2.0 s, the last at 3.96 s (a 25 Hz camera).
    assert (
        flag.detail
        == f"{topic}: over 50% of the depth image has no return for 2.0 s, 2.0 s to 4.0 s"
    )
    assert flag.value == pytest.approx(2.0)


@pytest.mark.unit
@pytest.mark.parametrize("encoding", ["protobuf", "json", "ros2"])
@pytest.mark.parametrize("codec", ["h264", "h265"])
def test_video_cameras_are_decoded_in_each_encoding(encoding: str, codec: str) -> None:
    """foxglove.CompressedVideo as Foxglove's SDK logs it (protobuf with its descriptor set,
    JSON with base64 data) and as foxglove_msgs in ROS 2, encoded by x264 / x265."""
    actions, _ = _arrays(6)
    data = foxglove_camera_episode(actions, encoding=encoding, codec=codec, frame=textured)
    decoded, result = _scored(data)
    assert result.flags == [] and decoded.cameras_not_scored == {}
    assert result.metrics["camera:/camera/front:frames"] == 150.0
    assert result.metrics["camera:/camera/front:rate_hz"] == pytest.approx(25.0)
    assert 20 <= len(decoded.cameras["/camera/front"].gray) <= 24  # ~4 samples a second, 6 s
    assert (result.metrics["camera:/camera/front:sharpness"] or 0) > 1000  # not grey mush


@pytest.mark.unit
@pytest.mark.parametrize("defect", ["frozen", "black", "blurred", "dropout", "stops early"])
def test_video_defects_are_flagged(defect: str) -> None:
    make, reason = DEFECTS[defect]
    actions, _ = _arrays(7)
    assert _score(foxglove_camera_episode(actions, frame=make)) == {reason}


def _rewrite_camera(data: bytes, change: Callable[[int, bytes], bytes | None]) -> bytes:
    """The file again with camera message k's payload replaced by change(k, payload)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    out = io.BytesIO()
    w = Writer(out)
    w.start()
    channels: dict[int, int] = {}
    k = 0
    for schema, channel, msg in make_reader(io.BytesIO(data)).iter_messages():
        if channel.id not in channels:
            sid = w.register_schema(schema.name, schema.encoding, schema.data) if schema else 0
            channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
        payload: bytes | None = msg.data
        if channel.topic == "/camera/front":
            payload, k = change(k, msg.data), k + 1
        if payload is not None:
            w.add_message(channels[channel.id], msg.log_time, payload, msg.publish_time)
    w.finish()
    return out.getvalue()


@pytest.mark.unit
def test_damaged_video_fails_only_its_frames_and_a_mid_stream_start_is_no_damage() -> None:
    import base64
    import json

    actions, _ = _arrays(8)
    data = foxglove_camera_episode(actions, encoding="json", frame=textured)

    def garble(k: int, payload: bytes) -> bytes:
        if not 40 <= k < 45:
            return payload
        body = json.loads(payload)
        raw = base64.b64decode(body["data"])
        noise = np.random.default_rng(k).integers(0, 256, len(raw) - 8, dtype=np.uint8)
        body["data"] = base64.b64encode(raw[:8] + noise.tobytes()).decode()
        return json.dumps(body).encode()

    decoded, result = _scored(_rewrite_camera(data, garble))
    assert {f.reason for f in result.flags} == {"camera_corrupt"}
    assert (result.metrics["camera:/camera/front:corrupt_frames"] or 0) >= 2
    assert decoded.streams["action"].values.shape == (STEPS, 7)
    # A recorder started between two keyframes: the first frames cannot be decoded, and that
    # is how video works, not a broken camera.
    decoded, result = _scored(_rewrite_camera(data, lambda k, p: None if k < 10 else p))
    assert result.flags == []
    # Frames 10..24 wait for the keyframe at 25 (one every 25 frames).
    assert result.metrics["camera:/camera/front:frames_before_keyframe"] == 15.0
    # A codec this build does not decode: the camera is not scored, and says why.
    vp8 = _rewrite_camera(data, lambda k, p: p.replace(b'"format": "h264"', b'"format": "vp8"'))
    decoded, result = _scored(vp8)
    assert (
        decoded.cameras == {}
        and "'vp8' is not decoded" in decoded.cameras_not_scored["/camera/front"]
    )


@pytest.mark.unit
def test_ros1_cameras_and_foxglove_raw_images_are_judged() -> None:
    """rosbag-converted ROS 1 files (JPEG and 16UC1 depth) and foxglove.RawImage in JSON."""
    actions, _ = _arrays(11)
    make, reason = DEFECTS["black"]
    assert _score(ros1_camera_episode(actions, frame=textured)) == set()
    assert _score(ros1_camera_episode(actions, frame=make)) == {reason}
    decoded, result = _scored(ros1_camera_episode(actions, camera="16UC1"))
    assert result.flags == [] and decoded.cameras["/usb_cam/image_raw"].depth
    stuck = ros1_camera_episode(
        actions, camera="16UC1", frame=lambda i: depth_scene(100 if 100 <= i < 200 else i)
    )
    assert _score(stuck) == {"camera_frozen"}
    assert _score(foxglove_raw_image_episode(actions, frame=textured)) == set()
    assert _score(foxglove_raw_image_episode(actions, frame=make)) == {reason}


@pytest.mark.unit
def test_foxglove_protobuf_images_are_judged() -> None:
    actions, _ = _arrays(9)
    clean = foxglove_camera_episode(actions, kind="image", encoding="protobuf", frame=textured)
    assert _score(clean) == set()
    make, reason = DEFECTS["black"]
    dark = foxglove_camera_episode(actions, kind="image", encoding="protobuf", frame=make)
    assert _score(dark) == {reason}


@pytest.mark.unit
def test_corrupt_frames_fail_those_frames_not_the_camera_or_the_episode() -> None:
    actions, states = _arrays(2)
    one, _ = ros2_camera_episode(actions, states, frame=textured, corrupt=(37,))
    assert _score(one) == set()  # a stray bad frame is counted, not flagged
    data, _ = ros2_camera_episode(actions, states, frame=textured, corrupt=(37, 80, 81, 82, 200))
    with tempfile.NamedTemporaryFile(suffix=".mcap") as f:
        Path(f.name).write_bytes(data)
        decoded = decode_episode(Path(f.name), MAPPING, LIMITS, cameras=CameraSampler())
    result = CAMERA.score(decoded, Context("e", "t", True, Policy()))
    assert {fl.reason for fl in result.flags} == {"camera_corrupt"}
    topic = "/camera/wrist/image_raw/compressed"
    assert result.metrics[f"camera:{topic}:corrupt_frames"] == 5.0
    assert result.metrics[f"camera:{topic}:rate_hz"] == pytest.approx(50, rel=0.05)
    assert decoded.streams["action"].values.shape == (STEPS, 7)  # the episode decodes


@pytest.mark.unit
def test_the_flags_name_the_camera_and_the_time_range() -> None:
    frames = np.arange(0, 6_000_000_000, 33_333_333, dtype=np.int64)
    samples = frames[::8]
    gray = [np.roll(textured(0)[:, :, 0], k, axis=1) for k in range(samples.size)]
    for k in range(10, 20):
        gray[k] = np.zeros_like(gray[k])
    health = judge_camera(
        "/cam/left", frames, samples.tolist(), gray, 0, (0, 6_000_000_000), Policy()
    )
    value, threshold, words = health.problems["camera_dark"]
    assert value == pytest.approx(2.67, abs=0.05) and threshold == 1.0
    assert words.startswith("frames are black or nearly for 2.7 s, 2.7 s to 5.1 s")
    assert health.metrics["dark_fraction"] == pytest.approx(10 / samples.size)
    assert set(health.problems) == {"camera_dark"}


def test_camera_flags_through_the_service_with_the_dataset_choosing_its_cameras(
    live: Live, api: httpx.Client
) -> None:
    actions, states = _arrays(3)
    ids = {}
    for defect in ("clean", "frozen", "black"):
        data, _ = ros2_camera_episode(actions, states, frame=DEFECTS[defect][0],
                                      metadata={"dataset": "cams", "task": defect})  # fmt: skip
        ids[defect] = api.post("/episodes", content=data, headers=OCTET).json()["id"]
    live.drain()
    for defect, eid in ids.items():
        ep = api.get(f"/episodes/{eid}").json()
        assert ep["status"] == "scored", ep
        camera_flags = {f["reason"] for f in ep["flags"] if f["reason"].startswith("camera_")}
        assert camera_flags == ({DEFECTS[defect][1]} if DEFECTS[defect][1] else set()), defect
        if defect == "black":
            flag = next(f for f in ep["flags"] if f["reason"] == "camera_dark")
            assert flag["detail"].startswith("/camera/wrist/image_raw/compressed: frames are black")
    reasons = api.get("/flags/reasons").json()
    assert (
        any(r["reason"] == "camera_frozen" for r in reasons)
        if isinstance(reasons, list)
        else "camera_frozen" in str(reasons)
    )
    # A dataset that names no camera scores none.
    cfg = api.get("/datasets/cams/config").json()
    cfg = {k: v for k, v in cfg.items() if k not in ("name", "check")}
    r = api.put("/datasets/cams/config", json={**cfg, "camera_topics": []})
    assert r.status_code == 200, r.text
    live.drain()
    ep = api.get(f"/episodes/{ids['black']}").json()
    assert not [f for f in ep["flags"] if f["reason"].startswith("camera_")]


def test_a_camera_missing_from_one_episode_of_a_camera_dataset_is_flagged_everywhere(
    live: Live, api: httpx.Client
) -> None:
    """Six episodes record the wrist camera, one was recorded with it unplugged: it is flagged
    camera_missing on its page, listed by the reason, and left out of the mix; a dataset
    without cameras flags nothing."""
    ids = []
    for i in range(7):
        actions, states = _arrays(20 + i)
        frame = (lambda k: None) if i == 3 else textured  # no frame at all: no camera
        data, _ = ros2_camera_episode(actions, states, frame=frame,
                                      metadata={"dataset": "wrist", "task": "pick"})  # fmt: skip
        ids.append(api.post("/episodes", content=data, headers=OCTET).json()["id"])
    live.drain()
    missing = ids[3]
    flags = {f["reason"]: f for f in api.get(f"/episodes/{missing}").json()["flags"]}
    assert set(flags) == {"camera_missing"}
    assert flags["camera_missing"]["relative"] is True
    assert flags["camera_missing"]["detail"] == (
        "fewer cameras than 100% of the other 6 baseline episodes; the others record "
        "/camera/wrist/image_raw/compressed"
    )
    assert api.get(f"/episodes/{missing}").json()["metrics"]["camera_count"]["value"] == 0.0
    for other in ids[:3] + ids[4:]:
        assert "camera_missing" not in {
            f["reason"] for f in api.get(f"/episodes/{other}").json()["flags"]
        }
    listed = api.get("/episodes", params={"dataset": "wrist", "reason": "camera_missing"}).json()
    assert [e["id"] for e in listed["items"]] == [missing]
    mix = api.get("/mix", params={"datasets": "wrist", "n": 60}).json()
    drawn = {e["episode_id"] for e in mix["entries"]}
    # Random walks: the 2σ jerk rule may flag one of them by chance, and it is left out too.
    clean = {i for i in ids if not api.get(f"/episodes/{i}").json()["flags"]}
    assert missing not in drawn and drawn == clean and len(clean) >= 5
    # Seven low-dimensional episodes: nobody has a camera, nobody misses one.
    for i in range(7):
        data, _ = ros2_camera_episode(*_arrays(40 + i), frame=lambda k: None,
                                      metadata={"dataset": "lowdim", "task": "pick"})  # fmt: skip
        api.post("/episodes", content=data, headers=OCTET)
    live.drain()
    listed = api.get("/episodes", params={"dataset": "lowdim", "reason": "camera_missing"}).json()
    assert listed["items"] == []


def test_a_lens_blurred_for_the_whole_episode_is_judged_against_the_dataset(
    live: Live, api: httpx.Client
) -> None:
    """Within one episode a smeared lens is its own normal; against the same camera in the
    dataset's other episodes it is out of focus."""
    meta = {"dataset": "focus", "task": "pick"}
    for i in range(6):
        data, _ = ros2_camera_episode(*_arrays(60 + i), frame=textured, metadata=meta)
        api.post("/episodes", content=data, headers=OCTET)
    live.drain()
    smeared, _ = ros2_camera_episode(
        *_arrays(70), frame=lambda i: blurred(textured(i)), metadata=meta
    )
    sharp, _ = ros2_camera_episode(*_arrays(71), frame=textured, metadata=meta)
    bad = api.post("/episodes", content=smeared, headers=OCTET).json()["id"]
    good = api.post("/episodes", content=sharp, headers=OCTET).json()["id"]
    live.drain()
    flags = {f["reason"]: f for f in api.get(f"/episodes/{bad}").json()["flags"]}
    assert set(flags) == {"camera_out_of_focus"}  # not camera_blurred: no stretch stands out
    assert flags["camera_out_of_focus"]["detail"].startswith(
        "/camera/wrist/image_raw/compressed: the whole episode is blurred: sharpness"
    )
    metrics = api.get(f"/episodes/{bad}").json()["metrics"]
    ratio = metrics["camera:/camera/wrist/image_raw/compressed:sharpness_vs_dataset"]["value"]
    assert ratio < 0.2
    assert api.get(f"/episodes/{good}").json()["flags"] == []


def test_the_frame_nearest_a_time_comes_back_as_a_thumbnail(live: Live, api: httpx.Client) -> None:
    from PIL import Image

    actions, states = _arrays(4)
    data, _ = ros2_camera_episode(actions, states, camera_every=2)  # a 25 Hz camera: steps 0, 2, ..
    eid = api.post("/episodes", content=data, headers=OCTET).json()["id"]
    live.drain()
    topic = "/camera/wrist/image_raw/compressed"
    r = api.get(f"/episodes/{eid}/frames", params={"topic": topic, "t": 1.0, "width": 32})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/jpeg"
    assert float(r.headers["Winnow-Frame-Time"]) == pytest.approx(1.0)  # step 50
    with Image.open(io.BytesIO(r.content)) as im:
        assert im.size == (32, 24)
        blue = np.asarray(im.convert("RGB"))[:, :, 2].mean()
    assert abs(blue - (50 * 11) % 256) < 6  # scene(i) carries i in its blue channel
    between = api.get(f"/episodes/{eid}/frames", params={"topic": topic, "t": 1.1})
    assert float(between.headers["Winnow-Frame-Time"]) in (pytest.approx(1.08), pytest.approx(1.12))
    again = api.get(f"/episodes/{eid}/frames", params={"topic": topic, "t": 1.0, "width": 32})
    assert again.content == r.content  # from the cache, the same bytes
    assert api.get(f"/episodes/{eid}/frames", params={"topic": "/nope"}).status_code == 404
    robot = live.client(live.key("robot"))
    assert robot.get(f"/episodes/{eid}/frames", params={"topic": topic}).status_code == 403
    from service.storage.orphans import sweep

    assert not sweep(live.runtime, 0.0).removed  # a cached thumbnail is no orphan


def test_video_and_depth_frames_come_back_as_thumbnails(live: Live, api: httpx.Client) -> None:
    """The frame at a time of a video stream is decoded from the keyframe before it; a depth
    frame comes back as a picture of the depth."""
    from PIL import Image

    actions, states = _arrays(10)
    video = foxglove_camera_episode(actions, encoding="protobuf", frame=scene, gop=40)
    vid = api.post("/episodes", content=video, headers=OCTET).json()["id"]
    depth = ros2_depth_episode(actions, states, "16UC1")
    did = api.post("/episodes", content=depth, headers=OCTET).json()["id"]
    live.drain()
    for t, step in ((1.0, 50), (2.4, 120), (0.0, 0)):  # 120: after the keyframe at frame 40
        r = api.get(f"/episodes/{vid}/frames", params={"topic": "/camera/front", "t": t})
        assert r.status_code == 200, r.text
        assert float(r.headers["Winnow-Frame-Time"]) == pytest.approx(t)
        with Image.open(io.BytesIO(r.content)) as im:
            blue = np.asarray(im.convert("RGB"))[:, :, 2].mean()
        assert abs(blue - (step * 11) % 256) < 8, (t, blue)  # scene(i) has i in its blue
    r = api.get(f"/episodes/{did}/frames", params={"topic": "/camera/depth/image_rect_raw"})
    assert r.status_code == 200, r.text
    with Image.open(io.BytesIO(r.content)) as im:
        pixels = np.asarray(im.convert("L")).astype(float)
    assert pixels.std() > 20  # the table's slope, near bright and far dark
    assert pixels[:8].mean() > pixels[-8:].mean()  # the top rows are nearer (0.6 m)


@pytest.mark.unit
def test_a_camera_whose_schema_does_not_parse_is_not_scored_and_fails_nothing() -> None:
    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    act = w.register_channel("/action", "json", w.register_schema("a", "jsonschema", b"{}"))
    bad = w.register_schema("sensor_msgs/msg/Image", "ros2msg", b"not a parseable schema {")
    cam = w.register_channel("/cam", "cdr", bad)
    for i in range(20):
        t = 10**18 + i * 20_000_000
        w.add_message(act, t, b'{"data": [%d, 0]}' % i, t)
        w.add_message(cam, t, b"\x00\x01\x00\x00garbage", t)
    w.finish()
    with tempfile.NamedTemporaryFile(suffix=".mcap") as f:
        Path(f.name).write_bytes(buf.getvalue())
        decoded = decode_episode(Path(f.name), MAPPING, LIMITS, cameras=CameraSampler())
    assert decoded.streams["action"].values.shape == (20, 2)
    assert decoded.cameras == {} and "cannot be parsed" in decoded.cameras_not_scored["/cam"]


def test_near_duplicates_find_a_recompressed_replay_and_not_another_demonstration(
    live: Live, api: httpx.Client
) -> None:
    from tests.cameras import jpeg

    rng = np.random.default_rng(12)
    actions, states = _arrays(5)
    other_actions, _ = _arrays(6)  # another demonstration of the same task
    meta = {"dataset": "teleop", "task": "pour the water"}
    original, _ = ros2_camera_episode(actions, states, frame=textured, metadata=meta)
    replay = actions + rng.normal(0, 0.002, actions.shape)  # recorded again, sensor noise
    again, _ = ros2_camera_episode(replay, states, frame=textured, metadata=meta)
    # Re-exported with other compression: the same frames as JPEG quality 40.
    import tests.cameras as cams

    real = cams.jpeg
    cams.jpeg = lambda pixels, quality=90: real(pixels, 40)
    try:
        recompressed, _ = ros2_camera_episode(actions, states, frame=textured, metadata=meta)
    finally:
        cams.jpeg = real
    assert recompressed != original and jpeg is real
    different, _ = ros2_camera_episode(other_actions, states, frame=textured, metadata=meta)
    ids = {}
    for name, data in (("original", original), ("replay", again),
                       ("recompressed", recompressed), ("different", different)):  # fmt: skip
        r = api.post("/episodes", content=data, headers=OCTET)
        assert r.status_code == 202, r.text
        ids[name] = r.json()["id"]
        live.drain()  # in upload order, as a fleet's uploads arrive
    flags = {
        name: {f["reason"]: f for f in api.get(f"/episodes/{eid}").json()["flags"]}
        for name, eid in ids.items()
    }
    assert "near_duplicate" not in flags["original"]  # the first of a pair is not flagged
    assert "near_duplicate" not in flags["different"]
    for name in ("replay", "recompressed"):
        flag = flags[name]["near_duplicate"]
        assert flag["detail"].startswith(f"twin {ids['original']}"), flag
    # A rescore finds the same pairs (the index is replaced, not appended to).
    cfg = {
        k: v
        for k, v in api.get("/datasets/teleop/config").json().items()
        if k not in ("name", "check")
    }
    assert api.put("/datasets/teleop/config", json=cfg).status_code == 200
    live.drain()
    assert "near_duplicate" in {
        f["reason"] for f in api.get(f"/episodes/{ids['replay']}").json()["flags"]
    }
    assert "near_duplicate" not in {
        f["reason"] for f in api.get(f"/episodes/{ids['original']}").json()["flags"]
    }


def test_manifest_overlap_finds_shared_and_near_duplicate_episodes(
    live: Live, api: httpx.Client
) -> None:
    rng = np.random.default_rng(13)
    base, states = _arrays(7)
    ids = {}
    files = {
        "train-a": (base, "train"),
        "train-b": (_arrays(8)[0], "train"),
        "val-twin": (base + rng.normal(0, 0.002, base.shape), "val"),  # the same demo, again
        "val-other": (_arrays(9)[0], "val"),
    }
    for name, (actions, dataset) in files.items():
        data, _ = ros2_camera_episode(actions, states, frame=textured,
                                      metadata={"dataset": dataset, "task": "sweep"})  # fmt: skip
        ids[name] = api.post("/episodes", content=data, headers=OCTET).json()["id"]
        live.drain()
    for eid in ids.values():  # keep them all, the twin included, to build the manifests
        api.post(f"/episodes/{eid}/review", json={"verdict": "keep"})
    train = api.post("/mixes", params={"datasets": "train", "n": 2, "strategy": "uniform"}).json()
    val = api.post("/mixes", params={"datasets": "val", "n": 2, "strategy": "uniform"}).json()
    both = api.post("/mixes", params={"n": 4, "strategy": "uniform"}).json()
    r = api.get(f"/mixes/{val['id']}/overlap", params={"with": train["id"]})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["same"] == [] and out["leaks"] == 1
    assert out["near"] == [{"episode_id": ids["val-twin"], "twin": ids["train-a"],
                            "trajectory_bits": 0, "frame_bits": 0}]  # fmt: skip
    shared = api.get(f"/mixes/{train['id']}/overlap", params={"with": both["id"]}).json()
    assert shared["same"] == sorted([ids["train-a"], ids["train-b"]]) and shared["leaks"] == 2
    missing = api.get(f"/mixes/{train['id']}/overlap", params={"with": "mix_nope"})
    assert missing.status_code == 404

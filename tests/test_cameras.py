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

from service.mcapio.cameras import CameraSampler
from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.scoring.camera import CAMERA, judge_camera
from service.scoring.policy import Policy
from service.scoring.registry import Context
from tests.cameras import blurred, ros2_camera_episode, textured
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


def _score(data: bytes) -> set[str]:
    with tempfile.NamedTemporaryFile(suffix=".mcap") as f:
        Path(f.name).write_bytes(data)
        decoded = decode_episode(Path(f.name), MAPPING, LIMITS, cameras=CameraSampler())
    result = CAMERA.score(decoded, Context("e", "t", True, Policy()))
    return {fl.reason for fl in result.flags}


@pytest.mark.unit
@pytest.mark.parametrize("defect", sorted(DEFECTS))
def test_each_injected_defect_is_flagged_and_the_clean_control_is_not(defect: str) -> None:
    make, reason = DEFECTS[defect]
    actions, states = _arrays()
    data, _ = ros2_camera_episode(actions, states, frame=make)
    assert _score(data) == ({reason} if reason else set())


@pytest.mark.unit
@pytest.mark.parametrize("camera", ["rgb8", "bgr8", "mono8"])
def test_raw_image_encodings_are_judged_too(camera: str) -> None:
    actions, states = _arrays(1)
    data, _ = ros2_camera_episode(actions, states, camera=camera, frame=textured)
    assert _score(data) == set()
    dark = lambda i: np.zeros((48, 64, 3), np.uint8) if i >= 150 else textured(i)  # noqa: E731
    data, _ = ros2_camera_episode(actions, states, camera=camera, frame=dark)
    assert _score(data) == {"camera_dark"}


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

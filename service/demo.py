"""`winnow demo`: synthetic episodes, a few deliberately bad, uploaded to a running server."""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np

from service.mcapio.write import ExtraTopic, write_episode


def _actions(rng: np.random.Generator, n: int) -> Any:
    # Each its own demonstration: every joint moves with its own amplitude, pace, phase and
    # offset. Episodes that all traced one curve were near-duplicates of each other, and the
    # demo's flagged queue showed little else.
    t = np.linspace(0, 1, n)[:, None]
    amp, pace = rng.uniform(0.3, 1.0, 7), rng.uniform(0.6, 1.4, 7)
    phase, offset = rng.uniform(0, 2 * np.pi, 7), rng.normal(0, 0.2, 7)
    return offset + amp * np.sin(2 * np.pi * pace * t + phase) + rng.normal(0, 0.01, (n, 7))


def _episode(rng: np.random.Generator, n: int, **kw: object) -> bytes:
    actions = _actions(rng, n)
    obs = np.cumsum(actions, axis=0) / n
    buf = io.BytesIO()
    write_episode(buf, actions=actions, observations=obs, **kw)  # type: ignore[arg-type]
    return buf.getvalue()


def example_episode() -> bytes:
    """One plausible episode in the convention (docs/mcap-convention.md), for trying the API
    by hand: 4 s at 50 Hz, a 7-dim action and a 14-dim state, labels in its `episode` record."""
    rng = np.random.default_rng(7)
    n = 200
    t = np.linspace(0, 2 * np.pi, n)
    actions = np.stack([0.4 * np.sin(t + k) for k in range(7)], axis=1)
    actions += rng.normal(0, 0.005, actions.shape)
    position = np.cumsum(actions, axis=0) / 50
    state = np.concatenate([position, actions], axis=1)
    meta = {
        "dataset": "pick",
        "task": "pick up the red cube and place it in the bin",
        "embodiment": "franka",
        "success": "true",
        "robot_id": "arm-1",
    }
    buf = io.BytesIO()
    write_episode(
        buf,
        actions=actions,
        observations=state,
        times_ns=np.arange(n, dtype=np.int64) * 20_000_000,
        metadata=meta,
    )
    return buf.getvalue()


def demo_files(seed: int = 0) -> list[tuple[str, bytes, str]]:
    """(label, bytes, what should happen) for the demo's uploads."""
    rng = np.random.default_rng(seed)
    camera = ExtraTopic(
        "/camera/rgb",
        "sensor_msgs/msg/Image",
        "ros2msg",
        b"not a parseable schema {",
        "cdr",
        bytes(2048),
        every=5,
    )
    files = []
    for i, encoding in enumerate(("json", "ros2", "protobuf", "ros1")):
        meta = {
            "dataset": "demo_pick",
            "task": "pick up the red block",
            "embodiment": "franka",
            "success": "true" if i % 2 == 0 else "false",
            "robot_id": f"arm-{i}",
        }
        data = _episode(rng, 120 + 20 * i, encoding=encoding, metadata=meta, extra_topics=[camera])
        files.append((f"{encoding} episode with a camera topic", data, "accepted, then scored"))
    short = _episode(rng, 3, metadata={"dataset": "demo_pick", "task": "pick"})
    files.append(("3-step episode, unknown success", short, "accepted, scored (length 3)"))
    files.append(("the first file again", files[0][1], "duplicate: same episode returned"))
    files.append(
        ("truncated file", files[1][1][: len(files[1][1]) // 2], "refused: 400 invalid_mcap")
    )
    files.append(
        ("a PNG, not an MCAP", b"\x89PNG\r\n\x1a\n" + bytes(64), "refused: 400 invalid_mcap")
    )
    nodataset = _episode(rng, 50, metadata={"task": "wave"})
    files.append(("no dataset in metadata", nodataset, "refused: 422 unprocessable"))
    return files


def scene_files(seed: int = 0) -> list[tuple[str, bytes]]:
    """Two small datasets for the curator UI, with the problems the flags exist to catch.

    `pick_place`: 23 smooth episodes of varied length plus one recorded twice (a near
    duplicate), one with NaNs, one shaky (high jerk), one with a 2-second clock gap, one far
    too long and one failure. `wipe_table`: 8
    episodes with more steps each, so the mixing weights differ by dataset size and length.
    """
    rng = np.random.default_rng(seed + 1)
    files: list[tuple[str, bytes]] = []

    def add(label: str, n: int, dataset: str, *, success: bool = True, **kw: Any) -> None:
        meta = {
            "dataset": dataset,
            "task": "pick the cube and place it in the bin"
            if dataset == "pick_place"
            else "wipe the table",
            "embodiment": "franka" if dataset == "pick_place" else "ur5",
            "success": "true" if success else "false",
            "robot_id": f"{dataset}-{len(files) % 3}",
        }
        files.append((label, _episode(rng, n, metadata=meta, **kw)))

    for i in range(23):
        add(f"pick_place smooth {i}", int(rng.normal(110, 12)), "pick_place")
    twice = _actions(rng, 112)
    files.append(("pick_place recorded", _raw(twice, "pick_place")))
    again = twice + rng.normal(0, 1e-4, twice.shape)  # the same demonstration, logged again
    files.append(("pick_place recorded twice", _raw(again, "pick_place")))
    nan = np.stack([np.sin(np.linspace(0, 6, 100) + k) for k in range(7)], axis=1)
    nan[40:43, 2] = np.nan
    files.append(("pick_place with NaN", _raw(nan, "pick_place")))
    shaky = np.stack([np.sin(np.linspace(0, 6, 100) + k) for k in range(7)], axis=1)
    shaky += rng.normal(0, 0.4, shaky.shape)
    files.append(("pick_place shaky", _raw(shaky, "pick_place")))
    times = np.arange(100, dtype=np.int64) * 100_000_000
    times[60:] += 2_000_000_000
    add("pick_place clock gap", 100, "pick_place", times_ns=times)
    add("pick_place far too long", 400, "pick_place")
    add("pick_place failed", 105, "pick_place", success=False)
    for i in range(8):
        add(f"wipe_table {i}", int(rng.normal(220, 20)), "wipe_table")
    return files


def _raw(actions: Any, dataset: str) -> bytes:
    buf = io.BytesIO()
    meta = {"dataset": dataset, "task": "pick the cube and place it in the bin", "success": "true"}
    write_episode(
        buf, actions=actions, observations=np.cumsum(actions, axis=0) / 100, metadata=meta
    )
    return buf.getvalue()


def upload_scene(client: Any, seed: int = 0) -> list[str]:
    """Upload `scene_files`; returns the episode ids in upload order (duplicates skipped)."""
    ids: list[str] = []
    for _label, data in scene_files(seed):
        ep = client.upload(data)
        if ep["id"] not in ids:
            ids.append(ep["id"])
    return ids


def _summary(ep: dict[str, Any]) -> str:
    if ep["status"] == "failed":
        return str(ep.get("error") or "")
    m = {k: v["value"] for k, v in ep["metrics"].items()}
    shown = [f"{k}={m[k]:g}" for k in ("length", "duration_s", "quality") if m.get(k) is not None]
    flags = ",".join(f["reason"] for f in ep["flags"])
    return "  ".join(shown) + (f"  flags: {flags}" if flags else "")


def run_demo(url: str, key: str, *, wait_s: float = 60.0) -> int:
    from winnow_client import WinnowAPIError, WinnowClient

    accepted: list[str] = []
    with WinnowClient(url, key) as client:
        for label, data, expect in demo_files():
            try:
                ep = client.upload(data)
                note = "duplicate of " if ep["duplicate"] else "accepted as "
                print(f"  {label:38} -> {note}{ep['id']}   (expected: {expect})")
                if ep["id"] not in accepted:
                    accepted.append(ep["id"])
            except WinnowAPIError as exc:
                print(f"  {label:38} -> {exc.status} {exc.code}: {exc.message[:70]}")
        scene = upload_scene(client)
        print(f"  {'curation scene: pick_place, wipe_table':38} -> {len(scene)} episodes")
        deadline = time.monotonic() + wait_s
        print("\nwaiting for the quality workers ...")
        for episode_id in accepted:
            done = client.wait_until_scored(episode_id, max(0.0, deadline - time.monotonic()))
            print(f"  {episode_id}  {done['status']:8} {_summary(dict(done))}")
        for episode_id in scene:
            client.wait_until_scored(episode_id, max(0.0, deadline - time.monotonic()))
    print(
        f"\nopen the curator UI: {url}/ui/  (sign in with the key you used here)\n"
        f"look at: {url}/episodes?flagged=true   {url}/datasets/demo_pick/report?format=text\n"
        f"         {url}/mix?T=2&n=20   {url}/docs   {url}/metrics"
    )
    return 0

"""The steps' clock: a stream logged in the network's bursts, read on its publisher's stamps.

rosbag2 logs each message when the recorder received it. Over Wi-Fi or a loaded DDS link a
50 Hz stream arrives in bursts (five messages within a fraction of a millisecond, then 100 ms
of nothing): on log time that is a pause of 10× the median interval at every burst, and a
jerk per second a million times too high. Its header stamps are steady."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from mcap.writer import Writer
from winnow_client import WinnowClient
from winnow_client.dataset import ManifestDataset
from winnow_client.dataset import decode as client_decode

from service.mcapio.decode import DecodeError, TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.scoring.core import score
from service.scoring.policy import Policy
from service.scoring.registry import Context
from tests import realistic
from tests.conftest import ADMIN_KEY, Live
from tests.factory import reasons, smooth

LIMITS = Limits(64 << 20, 64 << 20)
JS = "sensor_msgs/msg/JointState"
STAMPS = realistic.T0 + np.arange(300) * realistic.DT  # what the publisher stamped


def bursty(i: int) -> int:
    """Received in bursts of five every 100 ms, 0.05 ms apart, 95 ms late."""
    return realistic.T0 + (i // 5) * 100_000_000 + (i % 5) * 50_000 + 95_000_000


def _flags(path: Path, mapping: TopicMapping) -> tuple[np.ndarray, list[str], dict[str, Any]]:
    ep = decode_episode(path, {"action": mapping}, LIMITS)
    result = score(ep, Context("e", "pick", True, Policy()))
    return ep.streams["action"].log_time_ns, [f.reason for f in result.flags], result.metrics


@pytest.mark.parametrize("encoding", ["ros2", "ros1"])
def test_a_bursty_stream_is_read_on_its_header_stamps(tmp_path: Path, encoding: str) -> None:
    rows = smooth(300, 6, seed=1)
    data = (
        realistic.ros2_episode([("/joint_states", JS, rows)], times=bursty)
        if encoding == "ros2"
        else realistic.ros1_episode(rows, times=bursty)
    )
    path = tmp_path / "e.mcap"
    path.write_bytes(data)
    _, flags, metrics = _flags(path, TopicMapping("/joint_states"))
    assert "timing_gap" in flags  # on log time: a pause at every burst
    times, flags, stamped = _flags(path, TopicMapping("/joint_states", clock="header.stamp"))
    np.testing.assert_array_equal(times, STAMPS)
    assert flags == [] and stamped["rate_hz"] == pytest.approx(50.0)
    assert stamped["jerk_per_s3"] < metrics["jerk_per_s3"] / 100
    slow = decode_episode(
        path, {"action": TopicMapping("/joint_states", clock="header.stamp")}, LIMITS, fast=False
    )
    np.testing.assert_array_equal(slow.streams["action"].log_time_ns, STAMPS)
    assert slow.decoding["action"]["clock"] == "header.stamp"
    t, actions, _, _ = client_decode(path, "/joint_states", action_clock="header.stamp")
    np.testing.assert_array_equal(t, STAMPS)
    np.testing.assert_array_equal(actions, slow.streams["action"].values)


def test_publish_time_and_a_json_timestamp(tmp_path: Path) -> None:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="teleop-recorder 2.3")
    sid = w.register_schema("Cmd", "jsonschema", b'{"type": "object"}')
    cid = w.register_channel("/cmd", "json", sid)
    for i in range(50):
        stamp = int(STAMPS[i])
        body = {"timestamp": {"sec": stamp // 10**9, "nsec": stamp % 10**9}, "data": [i, -i]}
        w.add_message(cid, bursty(i), json.dumps(body).encode(), publish_time=stamp + 7)
    w.finish()
    path = tmp_path / "e.mcap"
    path.write_bytes(buf.getvalue())
    for clock, want in (("publish_time", STAMPS[:50] + 7), ("timestamp", STAMPS[:50])):
        ep = decode_episode(path, {"action": TopicMapping("/cmd", clock=clock)}, LIMITS)
        np.testing.assert_array_equal(ep.streams["action"].log_time_ns, want)
        t, _, _, _ = client_decode(path, "/cmd", action_clock=clock)
        np.testing.assert_array_equal(t, want)


def test_a_clock_field_the_messages_lack_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    multi = "std_msgs/msg/Float64MultiArray"
    path.write_bytes(realistic.ros2_episode([("/cmd", multi, smooth(40, 3))]))
    for fast in (True, False):
        with pytest.raises(DecodeError, match=re.escape("'header.stamp': no field 'header' (have")):
            decode_episode(
                path, {"action": TopicMapping("/cmd", clock="header.stamp")}, LIMITS, fast=fast
            )
    with pytest.raises(DecodeError, match=re.escape("field 'layout': not a time")):
        decode_episode(path, {"action": TopicMapping("/cmd", clock="layout")}, LIMITS)
    with pytest.raises(ValueError, match=re.escape("clock field 'header.stamp': no field")):
        client_decode(path, "/cmd", action_clock="header.stamp")


def test_a_publisher_that_never_stamps_is_named_on_its_clock(tmp_path: Path) -> None:
    """Many drivers leave header.stamp at zero. Timed by it, every step is at 0: flagged
    duplicate_stamps with the clock in use and the setting to change, not "log time"."""
    from mcap_ros2.writer import Writer as Ros2Writer

    js = "sensor_msgs/msg/JointState"
    buf = io.BytesIO()
    w = Ros2Writer(buf)
    schema = w.register_msgdef(js, realistic.MSGDEFS[js])
    for i, row in enumerate(smooth(80, 6)):
        msg = realistic.ros2_message(js, row, i, realistic.JOINTS[:6])
        msg["header"]["stamp"] = {"sec": 0, "nanosec": 0}
        t = realistic.T0 + i * realistic.DT
        w.write_message("/joint_states", schema, msg, log_time=t, publish_time=t)
    w.finish()
    path = tmp_path / "unstamped.mcap"
    path.write_bytes(buf.getvalue())
    ep = decode_episode(
        path, {"action": TopicMapping("/joint_states", clock="header.stamp")}, LIMITS
    )
    result = score(ep, Context("e", "pick", True, Policy()))
    flag = next(f for f in result.flags if f.reason == "duplicate_stamps")
    assert "all 80 messages carry one header.stamp" in flag.detail
    assert "action_clock" in flag.detail and "log time" not in flag.detail
    _, reasons_on_log_time, _ = _flags(path, TopicMapping("/joint_states"))
    assert "duplicate_stamps" not in reasons_on_log_time


def test_a_dataset_on_header_stamps(live: Live, tmp_path: Path) -> None:
    meta = {"dataset": "wifi", "task": "pick", "success": "true"}
    with WinnowClient(live.url, ADMIN_KEY) as c:
        body = {"action_topic": "/joint_states", "action_clock": "header.stamp"}
        r = c.http.put("/datasets/wifi/config", json=body)
        assert r.status_code == 200 and r.json()["action_clock"] == "header.stamp"
        truth = {}
        for k in range(2):
            rows = smooth(300, 6, seed=k)
            data = realistic.ros2_episode(
                [("/joint_states", JS, rows)], metadata=meta, times=bursty
            )
            truth[c.upload(data)["id"]] = rows
        live.drain()
        for eid in truth:
            assert reasons(c.http, eid) == {}
            ep = c.http.get(f"/episodes/{eid}").json()
            assert ep["decoding"]["action"]["clock"] == "header.stamp"
            assert ep["metrics"]["rate_hz"]["value"] == pytest.approx(50.0)
        manifest = c.mix(datasets=["wifi"], n=2, seed=1)
        assert manifest["mappings"]["wifi"]["action"]["clock"] == "header.stamp"
        for got in ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"):
            np.testing.assert_array_equal(got.times_ns, STAMPS)
            np.testing.assert_array_equal(got.actions, truth[got.episode_id])


def test_clocks_are_validated(api: httpx.Client) -> None:
    for clock in ("", "x" * 201, "a\x00b", 7, ["header.stamp"]):
        r = api.put("/datasets/nothing/config", json={"action_clock": clock})
        assert r.status_code == 422, (clock, r.status_code)


def test_a_local_conversion_on_header_stamps(tmp_path: Path) -> None:
    """`winnow-client convert --clock header.stamp`: the dataset's rate is the publisher's
    50 Hz, not the bursts' 20 kHz."""
    pytest.importorskip("pyarrow")
    from winnow_client.cli import main

    src = tmp_path / "bags"
    src.mkdir()
    for k in range(2):
        rows = smooth(300, 6, seed=k)
        data = realistic.ros2_episode([("/joint_states", JS, rows)], times=bursty)
        (src / f"e{k}.mcap").write_bytes(data)
    rates = {}
    for clock in (None, "header.stamp"):
        out = tmp_path / f"out-{clock}"
        args = ["convert", "mcap-to-lerobot", str(src), "--out", str(out)]
        args += ["--action-topic", "/joint_states", *(["--clock", clock] if clock else [])]
        assert main(args) == 0
        rates[clock] = json.loads((out / "meta" / "info.json").read_text())["fps"]
    assert rates["header.stamp"] == 50 and rates[None] != 50


def test_inspect_suggests_the_header_clock_for_a_bursty_recording(tmp_path: Path) -> None:
    from winnow_client.inspect import inspect

    rows = smooth(300, 6, seed=3)
    path = tmp_path / "e.mcap"
    path.write_bytes(realistic.ros2_episode([("/joint_states", JS, rows)], times=bursty))
    report = inspect(path)
    assert report["suggested"]["config"]["observation_clock"] == "header.stamp"
    assert any("log times come in bursts" in r for r in report["suggested"]["reasons"])
    steady = tmp_path / "steady.mcap"
    steady.write_bytes(realistic.ros2_episode([("/joint_states", JS, rows)]))
    assert "observation_clock" not in inspect(steady)["suggested"]["config"]

"""A recorder that crashed leaves an MCAP file that ends inside a record, with no Footer. It is
refused unless the upload accepts it (`accept_truncated=true`); then the episode holds what
the whole records hold, the worker and the Python client read the same messages, and the
episode is flagged `truncated_file`."""

from __future__ import annotations

import base64
import io
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import httpx
import numpy as np
import pytest
from winnow_client.dataset import decode as client_decode
from winnow_client.dataset import messages

from tests import realistic
from tests.conftest import ADMIN_KEY, Live
from tests.factory import reasons

OCTET = {"Content-Type": "application/octet-stream"}
TUS = {"Tus-Resumable": "1.0.0"}
LABELS = {"dataset": "crash", "task": "pick"}
ROWS = np.cumsum(np.random.default_rng(4).normal(scale=0.01, size=(600, 7)), axis=0)
# 12 s at 50 Hz of /joint_states in chunks of 4 KiB, as a robot's recorder writes them.
FULL = realistic.ros2_episode(
    [("/joint_states", "sensor_msgs/msg/JointState", ROWS)],
    metadata={"dataset": "crash", "task": "pick", "success": "true"},
    chunk_size=4096,
)


def _whole_messages(data: bytes) -> int:
    return sum(1 for _ in messages(io.BytesIO(data), ["/joint_states"]))


def _data_end(data: bytes) -> int:
    """Where the DataEnd record ends: after it the summary, no messages."""
    from mcap.records import DataEnd
    from mcap.stream_reader import StreamReader

    f = io.BytesIO(data)
    for record in StreamReader(f, emit_chunks=True).records:
        if isinstance(record, DataEnd):
            return f.tell()
    raise AssertionError("no DataEnd")


def test_a_crashed_recording_is_refused_unless_accepted_then_scored_from_its_whole_chunks(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    api.put("/datasets/crash/config", json={"action_topic": "/joint_states"}).raise_for_status()
    cut = FULL[: int(len(FULL) * 0.6)]  # the power went at 60 %, inside a chunk
    kept = _whole_messages(cut)
    assert 0 < kept < 600

    refused = api.post("/episodes", content=cut, headers=OCTET, params=LABELS)
    assert refused.status_code == 400, refused.text
    assert refused.json()["error"]["code"] == "invalid_mcap"
    assert "accept_truncated=true" in refused.json()["error"]["message"]

    params = {**LABELS, "accept_truncated": "true"}
    r = api.post("/episodes", content=cut, headers=OCTET, params=params)
    assert r.status_code == 202, r.text
    episode_id = r.json()["id"]
    truncated = r.json()["extra"]["truncated"]
    assert truncated["size_bytes"] == len(cut) and truncated["data_complete"] is False
    assert 0 < truncated["whole_bytes"] < len(cut)
    again = api.post("/episodes", content=cut, headers=OCTET, params=params)
    assert again.status_code == 200 and again.json()["id"] == episode_id  # the same bytes
    live.drain()

    ep = api.get(f"/episodes/{episode_id}").json()
    assert ep["status"] == "scored", ep["error"]
    assert ep["metrics"]["length"]["value"] == kept
    flag = reasons(api, episode_id)["truncated_file"]
    assert f"{kept} steps" in flag["detail"] and "crashed" in flag["detail"]
    assert api.get(f"/episodes/{episode_id}/mcap").content == cut  # stored as it came
    # The curator's views read it too: the plots, and what the file holds.
    series = api.get(f"/episodes/{episode_id}/series")
    assert series.status_code == 200, series.text
    inspected = api.get(f"/episodes/{episode_id}/inspect")
    assert inspected.status_code == 200, inspected.text
    topics = {t["topic"]: t for t in inspected.json()["topics"]}
    assert topics["/joint_states"]["messages"] == kept

    # The trainer reads the same messages: the first `kept` steps of the recording.
    path = tmp_path / "cut.mcap"
    path.write_bytes(cut)
    times, actions, _obs, _ = client_decode(path, "/joint_states", "/none")
    np.testing.assert_array_equal(actions, ROWS[:kept])
    assert times.size == kept

    # A corrupt chunk before the cut is refused all the same.
    bad = bytearray(cut)
    bad[2000] ^= 0xFF
    r = api.post("/episodes", content=bytes(bad), headers=OCTET, params=params)
    assert r.status_code == 400 and r.json()["error"]["code"] == "invalid_mcap", r.text


def test_a_cut_in_the_summary_loses_nothing_and_a_cut_header_has_nothing(
    live: Live, api: httpx.Client
) -> None:
    api.put("/datasets/crash/config", json={"action_topic": "/joint_states"}).raise_for_status()
    params = {**LABELS, "accept_truncated": "true"}
    in_summary = FULL[: _data_end(FULL) + 20]
    r = api.post("/episodes", content=in_summary, headers=OCTET, params=params)
    assert r.status_code == 202, r.text
    assert r.json()["extra"]["truncated"]["data_complete"] is True
    live.drain()
    ep = api.get(f"/episodes/{r.json()['id']}").json()
    assert ep["status"] == "scored" and ep["metrics"]["length"]["value"] == 600
    assert "truncated_file" not in reasons(api, ep["id"])  # every message is there

    for cut in (FULL[:5], FULL[:30]):  # inside the magic; inside the Header
        r = api.post("/episodes", content=cut, headers=OCTET, params=params)
        assert r.status_code == 400, r.text
        assert r.json()["error"]["code"] == "invalid_mcap"
    r = api.post("/episodes", content=FULL[:30], headers=OCTET, params=params)
    assert "nothing to score" in r.json()["error"]["message"]
    r = api.post(
        "/episodes", content=FULL[:30], headers=OCTET, params={"accept_truncated": "maybe"}
    )
    assert r.status_code == 422 and "accept_truncated" in r.text


def test_tus_and_archives_take_accept_truncated_too(live: Live, api: httpx.Client) -> None:
    cut = FULL[: int(len(FULL) * 0.5)]

    def tus(value: str) -> httpx.Response:
        meta = {"dataset": "crash", "accept_truncated": value}
        header = ",".join(f"{k} {base64.b64encode(v.encode()).decode()}" for k, v in meta.items())
        created = api.post(
            "/uploads", headers={**TUS, "Upload-Length": str(len(cut)), "Upload-Metadata": header}
        )
        if created.status_code != 201:
            return created
        headers = {**TUS, "Content-Type": "application/offset+octet-stream", "Upload-Offset": "0"}
        return api.patch(created.headers["Location"], content=cut, headers=headers)

    assert tus("maybe").status_code == 400
    refused = tus("false")
    assert refused.status_code == 400 and "accept_truncated" in refused.text
    done = tus("true")
    assert done.status_code == 204, done.text
    episode_id = done.headers["Winnow-Episode-Id"]
    assert api.get(f"/episodes/{episode_id}").json()["extra"]["truncated"]["whole_bytes"] > 0

    buf = io.BytesIO()
    other = FULL[: int(len(FULL) * 0.7)]
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("crashed.mcap")
        info.size = len(other)
        tar.addfile(info, io.BytesIO(other))
    tar_headers = {"Content-Type": "application/x-tar"}
    refused_batch = api.post(
        "/episodes/batch", content=buf.getvalue(), headers=tar_headers, params=LABELS
    )
    assert refused_batch.json()["items"][0]["status"] == 400, refused_batch.text
    batch = api.post(
        "/episodes/batch",
        content=buf.getvalue(),
        headers=tar_headers,
        params={**LABELS, "accept_truncated": "true"},
    )
    assert batch.status_code == 200, batch.text
    assert batch.json()["items"][0]["status"] == 202, batch.text
    assert batch.json()["stored"] == 1


@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_the_cli_says_how_to_send_a_crashed_recording_and_sends_it(
    live: Live, api: httpx.Client, tmp_path: Path
) -> None:
    logs = tmp_path / "robot_logs"
    logs.mkdir()
    (logs / "whole.mcap").write_bytes(FULL)
    (logs / "crashed.mcap").write_bytes(FULL[: len(FULL) // 2])
    env = {**os.environ, "WINNOW_URL": live.url, "WINNOW_API_KEY": ADMIN_KEY}

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        command = [sys.executable, "-m", "winnow_client", "upload", str(logs), *args]
        return subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)

    first = cli("--dataset", "crash", "--no-progress")  # both in one archive
    assert first.returncode == 1 and "uploaded 1, skipped 0" in first.stdout, first.stdout
    assert "crashed.mcap" in first.stdout and "send it with --accept-truncated" in first.stdout
    # Alone, it goes over tus: refused when it completes, its upload URL in the record.
    again = cli("--dataset", "crash", "--no-progress")
    assert again.returncode == 1 and "send it with --accept-truncated" in again.stdout
    # Sent anew, not resumed from that refused upload (which once looped here for ever).
    second = cli("--dataset", "crash", "--no-progress", "--accept-truncated")
    assert second.returncode == 0 and "uploaded 1, skipped 1" in second.stdout, second.stdout
    items = api.get("/episodes", params={"dataset": "crash"}).json()["items"]
    assert sorted(bool(e["extra"].get("truncated")) for e in items) == [False, True]

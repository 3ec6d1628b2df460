"""The LeRobot-format converter: parquet episodes + meta/ on disk → MCAP, values exact."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from winnow_client import WinnowClient
from winnow_client.cli import main as cli
from winnow_client.lerobot import convert

from tests.conftest import ADMIN_KEY, Live

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")


def _fixture(root: Path, episodes: int = 3) -> dict[int, dict[str, np.ndarray]]:
    """A small LeRobot v2.1 dataset: float32 actions and states, timestamps at 30 fps."""
    rng = np.random.default_rng(0)
    (root / "meta").mkdir(parents=True)
    info = {
        "codebase_version": "v2.1",
        "robot_type": "so100",
        "fps": 30,
        "chunks_size": 1000,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "features": {
            "action": {"dtype": "float32", "shape": [6]},
            "observation.state": {"dtype": "float32", "shape": [8]},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info))
    tasks = ["pick the red block", "open the drawer"]
    (root / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(tasks))
    )
    truth: dict[int, dict[str, np.ndarray]] = {}
    lines = []
    for e in range(episodes):
        n = 40 + 7 * e
        action = rng.normal(size=(n, 6)).astype(np.float32)
        state = rng.normal(size=(n, 8)).astype(np.float32)
        stamps = (np.arange(n) / 30).astype(np.float32)
        table = pa.table(
            {
                "action": pa.array(list(action), type=pa.list_(pa.float32())),
                "observation.state": pa.array(list(state), type=pa.list_(pa.float32())),
                "timestamp": pa.array(stamps),
                "frame_index": pa.array(np.arange(n)),
                "episode_index": pa.array(np.full(n, e)),
                "task_index": pa.array(np.full(n, e % 2)),
            }
        )
        path = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        lines.append(json.dumps({"episode_index": e, "tasks": [tasks[e % 2]], "length": n}))
        truth[e] = {"action": action, "state": state, "t": stamps}
    (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return truth


def _read(path: Path) -> tuple[dict[str, list[list[float]]], dict[str, list[int]], dict[str, str]]:
    values: dict[str, list[list[float]]] = {}
    times: dict[str, list[int]] = {}
    meta: dict[str, str] = {}
    reader = make_reader(io.BytesIO(path.read_bytes()))
    for _schema, channel, message in reader.iter_messages():
        values.setdefault(channel.topic, []).append(json.loads(message.data)["data"])
        times.setdefault(channel.topic, []).append(message.log_time)
    for record in reader.iter_metadata():
        meta = dict(record.metadata)
    return values, times, meta


def test_lerobot_episodes_round_trip_exactly(tmp_path: Path) -> None:
    truth = _fixture(tmp_path / "aloha_sim")
    files = convert(tmp_path / "aloha_sim", tmp_path / "out")
    assert [f.name for f in files] == [f"aloha_sim_episode_{e:06d}.mcap" for e in range(3)]
    for e, path in enumerate(files):
        values, times, meta = _read(path)
        assert np.array_equal(np.array(values["/action"]), truth[e]["action"].astype(np.float64))
        state = np.array(values["/observation/state"])
        assert np.array_equal(state, truth[e]["state"].astype(np.float64))
        expected_t = np.rint(truth[e]["t"].astype(np.float64) * 1e9).astype(np.int64)
        assert times["/action"] == expected_t.tolist()
        assert meta["dataset"] == "aloha_sim" and meta["lerobot_episode_index"] == str(e)
        assert meta["task"] == ["pick the red block", "open the drawer"][e % 2]


@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_converted_episodes_upload_and_score(live: Live, tmp_path: Path) -> None:
    truth = _fixture(tmp_path / "sim")
    assert cli(["convert-lerobot", str(tmp_path / "sim"), str(tmp_path / "mcap")]) == 0
    with WinnowClient(live.url, ADMIN_KEY) as c:
        ids = [c.upload(p)["id"] for p in sorted((tmp_path / "mcap").glob("*.mcap"))]
        live.drain()
        eps = [c.episode(i) for i in ids]
    assert [e["metrics"]["length"]["value"] for e in eps] == [
        len(truth[k]["action"]) for k in range(3)
    ]
    assert {e["status"] for e in eps} == {"scored"} and eps[0]["dataset"] == "sim"
    assert {e["embodiment"] for e in eps} == {"so100"}  # from info.json's robot_type
    assert eps[1]["extra"]["lerobot_episode_index"] == "1"


def test_layouts_the_converter_cannot_read_are_refused_plainly(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"no meta/info\.json"):
        convert(tmp_path, tmp_path / "out")
    _fixture(tmp_path / "v3")
    info = tmp_path / "v3" / "meta" / "info.json"
    info.write_text(json.dumps({**json.loads(info.read_text()), "codebase_version": "v3.0"}))
    with pytest.raises(ValueError, match=r"v3\.0 is not supported"):
        convert(tmp_path / "v3", tmp_path / "out")

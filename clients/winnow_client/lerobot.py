"""LeRobot-format datasets on disk → one MCAP per episode, ready for `winnow-client upload`.

Reads the v2.0/v2.1 layout. From `meta/info.json` it uses:

- `codebase_version` — "v2.0" or "v2.1" (v3.0 stores many episodes per file and is refused
  with a clear message; a missing version is read as v2);
- `robot_type` — becomes each episode's `embodiment` (e.g. "so100", "koch", "aloha");
- `fps` — the clock when a parquet file has no `timestamp` column (default 30);
- `data_path` and `chunks_size` — where each episode's parquet file is (LeRobot's defaults
  when absent).

Then `meta/episodes.jsonl` (episode_index, tasks), `meta/tasks.jsonl`, and one parquet file per
episode with `action`, `observation.state`, `timestamp` (and `next.success` when the dataset has
it). Each episode becomes `<out>/<dataset>_episode_<index>.mcap` written by EpisodeRecorder:
actions and states as JSON float lists (values round-trip exactly: float32 widens to float64
without loss and JSON keeps every float64 digit), timestamps to the nanosecond, the task, the
embodiment and the LeRobot episode index in the `episode` metadata. Video frames
(`observation.images.*`) stay in the source dataset. Needs `pyarrow`
(`pip install 'winnow-client[lerobot]'`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from winnow_client.recorder import EpisodeRecorder

DEFAULT_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"


def _jsonl(path: Path) -> Iterator[dict[str, Any]]:
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                yield json.loads(line)


def _column(table: Any, name: str) -> np.ndarray | None:
    if name not in table.column_names:
        return None
    return np.asarray(table[name].to_pylist(), dtype=np.float64)


def convert(root: Path, out_dir: Path, *, dataset: str | None = None) -> list[Path]:
    """Write one MCAP per episode of the LeRobot dataset at `root`; returns the files."""
    import pyarrow.parquet as pq

    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise ValueError(f"{root} is not a LeRobot dataset: no meta/info.json")
    info = json.loads(info_path.read_text())
    version = str(info.get("codebase_version", "v2"))
    if not version.startswith("v2"):
        raise ValueError(
            f"{root}: LeRobot {version} is not supported; this converter reads the v2.0/v2.1 "
            "layout (one parquet file per episode)"
        )
    embodiment = str(info.get("robot_type") or "")
    template = info.get("data_path", DEFAULT_DATA_PATH)
    chunk_size = int(info.get("chunks_size", 1000))
    tasks = {int(t["task_index"]): t["task"] for t in _jsonl(root / "meta" / "tasks.jsonl")}
    name = dataset or root.name
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for ep in _jsonl(root / "meta" / "episodes.jsonl"):
        index = int(ep["episode_index"])
        source = root / template.format(episode_chunk=index // chunk_size, episode_index=index)
        table = pq.read_table(source)
        actions = _column(table, "action")
        if actions is None:
            raise ValueError(f"{source}: no 'action' column")
        state = _column(table, "observation.state")
        stamps = _column(table, "timestamp")
        if stamps is None:
            stamps = np.arange(len(actions)) / float(info.get("fps", 30))
        t_ns = np.rint(stamps * 1e9).astype(np.int64)
        task = (ep.get("tasks") or [None])[0]
        if task is None and "task_index" in table.column_names:
            task = tasks.get(int(table["task_index"][0].as_py()), "")
        success_col = _column(table, "next.success")
        success = bool(success_col[-1]) if success_col is not None and len(success_col) else None
        path = out_dir / f"{name}_episode_{index:06d}.mcap"
        with EpisodeRecorder(
            path,
            dataset=name,
            task=task or "",
            embodiment=embodiment,
            success=success,
            extra={"lerobot_episode_index": str(index), "source_format": "lerobot"},
        ) as rec:
            for i in range(len(actions)):
                rec.action(int(t_ns[i]), actions[i])
                if state is not None:
                    rec.observation(int(t_ns[i]), state[i])
        written.append(path)
    return written

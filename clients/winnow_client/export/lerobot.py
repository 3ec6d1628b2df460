"""The LeRobot layouts, v3.0 (many episodes per file) and v2.1 (one parquet per episode).

Both hold one row per frame: `index` (over the whole dataset), `episode_index`,
`frame_index`, `timestamp` (float32 seconds since the episode's first frame), `task_index`,
`action` and `observation.state` (float32, with the dimension names in `meta/info.json`), and
each camera as an `image` feature (the recorded JPEG/PNG bytes, as LeRobot stores images
without video). Beside the layout LeRobot defines, every export carries:

- `meta/winnow_weights.parquet`: per frame (`index`, `episode_index`, `frame_index`,
  `weight`): the episode's curation weight times how often the manifest lists it (0 in an
  untrimmed idle head/tail); give it to a `WeightedRandomSampler` to train on the manifest's
  proportions. Episodes are written once, not repeated: a repeat would copy its frames (and
  camera bytes) into the dataset again, and the proportions it expresses fit in one weight.
- Each episode's provenance (`winnow/...` columns in v3.0's episodes parquet, a `winnow`
  object per line of v2.1's `episodes.jsonl`): Winnow episode id, sha256, dataset, robot id,
  operator, flags, verdict, repeats.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from winnow_client.export import stats as st
from winnow_client.export.frames import Frames
from winnow_client.export.source import SourceEpisode

CHUNKS_SIZE = 1000
DATA_FILE_MB = 100
V3_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_EPISODES = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V2_DATA = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V2_VIDEO = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
SCALARS = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
PROVENANCE = ("episode_id", "sha256", "dataset", "robot_id", "operator", "verdict")


def image_shape(data: bytes) -> list[int]:
    import io

    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        w, h = im.size
    return [h, w, 3]


def features(frames: Frames, names: dict[str, list[str]]) -> dict[str, dict[str, Any]]:
    """info.json's `features` for the episode's streams (the export's, fixed by the first)."""
    out: dict[str, dict[str, Any]] = {}

    def vec(key: str, width: int) -> None:
        given = names.get(key) or []
        out[key] = {
            "dtype": "float32",
            "shape": [width],
            "names": list(given) if len(given) == width else [f"{key}_{i}" for i in range(width)],
        }

    vec("action", frames.action.shape[1])
    if frames.state is not None:
        vec("observation.state", frames.state.shape[1])
    for cam, imgs in sorted(frames.images.items()):
        out[cam] = {
            "dtype": "image",
            "shape": image_shape(imgs[0]),
            "names": ["height", "width", "channel"],
        }
    for key, dtype in SCALARS.items():
        out[key] = {"dtype": dtype, "shape": [1], "names": None}
    return out


def _hf_features(feats: dict[str, dict[str, Any]], list_type: str) -> dict[str, Any]:
    """The `huggingface` schema metadata `datasets` reads the column types from (images
    especially: without it a struct of bytes is not an Image)."""
    out: dict[str, Any] = {}
    for key, f in feats.items():
        if f["dtype"] == "image":
            out[key] = {"_type": "Image"}
        elif key in SCALARS:
            out[key] = {"dtype": f["dtype"], "_type": "Value"}
        else:
            out[key] = {
                "feature": {"dtype": f["dtype"], "_type": "Value"},
                "length": f["shape"][0],
                "_type": list_type,
            }
    return out


def _schema(feats: dict[str, dict[str, Any]], list_type: str) -> Any:
    import pyarrow as pa

    fields = []
    for key, f in feats.items():
        if f["dtype"] == "image":
            typ = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        elif key in SCALARS:
            typ = pa.float32() if f["dtype"] == "float32" else pa.int64()
        else:
            typ = pa.list_(pa.float32(), f["shape"][0])
        fields.append(pa.field(key, typ))
    meta = {"huggingface": json.dumps({"info": {"features": _hf_features(feats, list_type)}})}
    return pa.schema(fields, metadata=meta)


def _table(
    frames: Frames, feats: dict[str, Any], schema: Any, ep_index: int, start: int, task_index: int
) -> Any:
    import pyarrow as pa

    n = len(frames)
    cols: dict[str, Any] = {}
    for key, f in feats.items():
        if key == "timestamp":
            cols[key] = pa.array(frames.seconds.astype(np.float32))
        elif key == "frame_index":
            cols[key] = pa.array(np.arange(n, dtype=np.int64))
        elif key == "episode_index":
            cols[key] = pa.array(np.full(n, ep_index, dtype=np.int64))
        elif key == "index":
            cols[key] = pa.array(np.arange(start, start + n, dtype=np.int64))
        elif key == "task_index":
            cols[key] = pa.array(np.full(n, task_index, dtype=np.int64))
        elif f["dtype"] == "image":
            cols[key] = pa.array(
                [{"bytes": b, "path": None} for b in frames.images[key]],
                type=schema.field(key).type,
            )
        else:
            values = frames.action if key == "action" else frames.state
            assert values is not None
            flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1))
            cols[key] = pa.FixedSizeListArray.from_arrays(flat, f["shape"][0])
    return pa.Table.from_arrays([cols[k] for k in feats], schema=schema)


def episode_stats(
    frames: Frames, feats: dict[str, Any], ep_index: int, start: int, task_index: int
) -> dict[str, Any]:
    n = len(frames)
    out: dict[str, Any] = {
        "action": st.vector_stats(frames.action),
        "timestamp": st.vector_stats(frames.seconds.astype(np.float32)),
        "frame_index": st.vector_stats(np.arange(n)),
        "episode_index": st.vector_stats(np.full(n, ep_index)),
        "index": st.vector_stats(np.arange(start, start + n)),
        "task_index": st.vector_stats(np.full(n, task_index)),
    }
    if "observation.state" in feats and frames.state is not None:
        out["observation.state"] = st.vector_stats(frames.state)
    for key, f in feats.items():
        if f["dtype"] == "image":
            out[key] = st.image_stats(frames.images[key])
    return out


def provenance(ep: SourceEpisode) -> dict[str, Any]:
    p = ep.provenance
    return {
        **{k: str(p.get(k) or "") for k in PROVENANCE},
        "flags": [str(f) for f in p.get("flags") or []],
        "repeats": int(ep.repeats),
        "weight": float(ep.weight),
    }


class LeRobotWriter:
    """Writes episodes as they come; `finish` writes the metadata that needs all of them."""

    def __init__(self, root: Path, version: str, names: dict[str, list[str]]) -> None:
        self.root, self.version, self.names = root, version, names
        self.feats: dict[str, Any] | None = None
        self.schema: Any = None
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict[str, Any]] = []
        self.ep_stats: list[dict[str, Any]] = []
        self.weights: list[Any] = []
        self.frames = 0
        self._writer: Any = None
        self._file = (0, 0)
        self._file_bytes = 0
        self._file_from = 0

    # --- one episode -------------------------------------------------------------------
    def missing(self, frames: Frames) -> list[str]:
        """Features of the export this episode cannot supply (it is then left out)."""
        if self.feats is None:
            return []
        gone = []
        for key, f in self.feats.items():
            if (key == "observation.state" and frames.state is None) or (
                f["dtype"] == "image" and key not in frames.images
            ):
                gone.append(key)
        if frames.action.shape[1] != self.feats["action"]["shape"][0]:
            gone.append("action (another width)")
        st_w = self.feats.get("observation.state", {}).get("shape", [None])[0]
        if frames.state is not None and st_w is not None and frames.state.shape[1] != st_w:
            gone.append("observation.state (another width)")
        return gone

    def add(self, ep: SourceEpisode, frames: Frames) -> None:
        if self.feats is None:
            self.feats = features(frames, self.names)
            self.schema = _schema(self.feats, "List" if self.version == "v3.0" else "Sequence")
        task_index = self.tasks.setdefault(ep.task, len(self.tasks))
        index, start, n = len(self.episodes), self.frames, len(frames)
        table = _table(frames, self.feats, self.schema, index, start, task_index)
        stats = episode_stats(frames, self.feats, index, start, task_index)
        row: dict[str, Any] = {"episode_index": index, "tasks": [ep.task], "length": n}
        if self.version == "v3.0":
            row.update(self._v3_rows(table))
        else:
            self._v2_file(table, index)
        row["winnow"] = provenance(ep)
        self.episodes.append(row)
        self.ep_stats.append(stats)
        self.weights.append((index, start, frames.weight))
        self.frames += n

    def _v3_rows(self, table: Any) -> dict[str, Any]:
        import pyarrow.parquet as pq

        if self._writer is not None and self._file_bytes >= DATA_FILE_MB * 1_000_000:
            self._writer.close()
            self._writer = None
            chunk, file = self._file
            file += 1
            if file >= CHUNKS_SIZE:
                chunk, file = chunk + 1, 0
            self._file = (chunk, file)
        chunk, file = self._file
        if self._writer is None:
            path = self.root / V3_DATA.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(str(path), self.schema, compression="snappy")
            self._file_bytes = 0
        self._writer.write_table(table, row_group_size=max(1, table.num_rows))
        self._file_bytes += table.nbytes
        return {
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": self.frames,
            "dataset_to_index": self.frames + table.num_rows,
        }

    def _v2_file(self, table: Any, index: int) -> None:
        import pyarrow.parquet as pq

        path = self.root / V2_DATA.format(episode_chunk=index // CHUNKS_SIZE, episode_index=index)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, str(path), compression="snappy")

    # --- the whole export ----------------------------------------------------------------
    def finish(self, fps: int, robot_type: str, splits: dict[str, str]) -> dict[str, Any]:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._writer is not None:
            self._writer.close()
        meta = self.root / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        feats = self.feats or {}
        total_stats = (
            {k: st.merge([s[k] for s in self.ep_stats]) for k in self.ep_stats[0]}
            if self.ep_stats
            else {}
        )
        info: dict[str, Any] = {
            "codebase_version": self.version,
            "robot_type": robot_type or None,
            "total_episodes": len(self.episodes),
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": CHUNKS_SIZE,
            "fps": fps,
            "splits": splits,
            "features": feats,
        }
        if self.version == "v3.0":
            info.update(
                data_files_size_in_mb=DATA_FILE_MB,
                video_files_size_in_mb=200,
                data_path=V3_DATA,
                video_path=None,
            )
            self._v3_meta(total_stats)
        else:
            info.update(
                total_videos=0,
                total_chunks=max(1, -(-len(self.episodes) // CHUNKS_SIZE)),
                data_path=V2_DATA,
                video_path=None,
            )
            self._v2_meta()
        _json(meta / "info.json", info)
        _json(meta / "stats.json", total_stats)
        w = self.weights
        index = np.concatenate([np.arange(s, s + len(x)) for _, s, x in w]) if w else np.empty(0)
        table = pa.table(
            {
                "index": pa.array(index.astype(np.int64)),
                "episode_index": pa.array(
                    np.concatenate([np.full(len(x), e) for e, _, x in w]).astype(np.int64)
                    if w
                    else np.empty(0, np.int64)
                ),
                "frame_index": pa.array(
                    np.concatenate([np.arange(len(x)) for _, _, x in w]).astype(np.int64)
                    if w
                    else np.empty(0, np.int64)
                ),
                "weight": pa.array(
                    np.concatenate([x for _, _, x in w]) if w else np.empty(0, np.float64)
                ),
            }
        )
        pq.write_table(table, str(meta / "winnow_weights.parquet"), compression="snappy")
        return info

    def _v3_meta(self, total_stats: dict[str, Any]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        names = list(self.tasks)
        pandas_meta = {
            "index_columns": ["task"],
            "column_indexes": [],
            "columns": [
                {
                    "name": "task_index",
                    "field_name": "task_index",
                    "pandas_type": "int64",
                    "numpy_type": "int64",
                    "metadata": None,
                },
                {
                    "name": "task",
                    "field_name": "task",
                    "pandas_type": "unicode",
                    "numpy_type": "object",
                    "metadata": None,
                },
            ],
            "creator": {"library": "winnow-client", "version": "0.3"},
            "pandas_version": "2.2.0",
        }
        tasks = pa.table(
            {"task_index": pa.array(range(len(names)), pa.int64()), "task": pa.array(names)}
        ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
        pq.write_table(tasks, str(self.root / "meta" / "tasks.parquet"))
        rows: dict[str, list[Any]] = {}
        for ep, stats in zip(self.episodes, self.ep_stats, strict=True):
            flat: dict[str, Any] = {k: v for k, v in ep.items() if k != "winnow"}
            flat["meta/episodes/chunk_index"] = 0
            flat["meta/episodes/file_index"] = 0
            for feat, s in stats.items():
                for name, value in s.items():
                    flat[f"stats/{feat}/{name}"] = value
            for k, v in ep["winnow"].items():
                flat[f"winnow/{k}"] = v
            for k, v in flat.items():
                rows.setdefault(k, []).append(v)
        path = self.root / V3_EPISODES.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(rows), str(path), compression="snappy")

    def _v2_meta(self) -> None:
        meta = self.root / "meta"
        _jsonl(meta / "episodes.jsonl", self.episodes)
        _jsonl(meta / "tasks.jsonl", [{"task_index": i, "task": t} for t, i in self.tasks.items()])
        _jsonl(
            meta / "episodes_stats.jsonl",
            [{"episode_index": i, "stats": s} for i, s in enumerate(self.ep_stats)],
        )


def _json(path: Path, body: Any) -> None:
    path.write_text(json.dumps(body, indent=4, sort_keys=False) + "\n")


def _jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))

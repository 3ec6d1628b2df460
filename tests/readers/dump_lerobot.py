"""Run inside a LeRobot venv: load a dataset with LeRobot's own LeRobotDataset and write what
it yields as JSON (argv: dataset root, output file). No Winnow code is imported here."""

import json
import sys
from importlib.metadata import version

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, out = sys.argv[1], sys.argv[2]
ds = LeRobotDataset("winnow/export", root=root)
frames = []
for i in range(len(ds)):
    item = ds[i]
    row = {
        "index": int(item["index"]),
        "episode_index": int(item["episode_index"]),
        "frame_index": int(item["frame_index"]),
        "timestamp": float(item["timestamp"]),
        "action": item["action"].numpy().astype(float).tolist(),
        "task": item["task"],
    }
    if "observation.state" in item:
        row["observation.state"] = item["observation.state"].numpy().astype(float).tolist()
    for key in ds.meta.camera_keys:
        img = item[key].numpy()  # (C, H, W) float in [0, 1]
        row[key] = {
            "shape": list(img.shape),
            "mean": img.reshape(img.shape[0], -1).mean(1).tolist(),
        }
    frames.append(row)
stats = {
    k: {s: np.asarray(v).astype(float).tolist() for s, v in ds.meta.stats[k].items()}
    for k in ("action", "observation.state")
    if k in ds.meta.stats
}
info = ds.meta.info
with open(out, "w") as f:
    json.dump(
        {
            "lerobot": version("lerobot"),
            "codebase_version": info["codebase_version"],
            "fps": ds.fps,
            "num_episodes": ds.num_episodes,
            "num_frames": ds.num_frames,
            "splits": info.get("splits"),
            "camera_keys": list(ds.meta.camera_keys),
            "frames": frames,
            "stats": stats,
        },
        f,
    )

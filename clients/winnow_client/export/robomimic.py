"""robomimic-style HDF5: one file, `data.hdf5`.

    data            attrs: total (frames), env_args (JSON: env_name, type, env_kwargs)
    data/demo_N     attrs: num_samples, winnow (JSON provenance)
        actions     (n, action dims) float64, as recorded
        states      (n, state dims) float64 (the flat simulator state slot; here the state)
        rewards     (n,) float64: 1 on the last frame of a successful episode, else 0
        dones       (n,) int64: 1 on the last frame
        obs/state   (n, state dims) float64
        obs/<camera>  (n, H, W, 3) uint8
    mask/train, mask/valid   the demo names on each side of the split

A manifest that lists an episode k times gets k demos: the first holds the data and the
others are HDF5 hard links to it, so robomimic's loader (which has no per-demo weights) sees
the manifest's proportions at no extra size.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from winnow_client.export.frames import Frames
from winnow_client.export.lerobot import provenance
from winnow_client.export.source import SourceEpisode
from winnow_client.export.stats import decode_image

FILE = "data.hdf5"


class RobomimicWriter:
    def __init__(self, root: Path, names: dict[str, list[str]]) -> None:
        import h5py

        root.mkdir(parents=True, exist_ok=True)
        # Fixed library bounds and no object timestamps: the same input, the same bytes.
        self.file = h5py.File(root / FILE, "w", libver=("earliest", "v110"), track_order=False)
        self.data = self.file.create_group("data")
        self.names = names
        self.demos: list[tuple[str, bool]] = []  # (name, validation)
        self.total = 0
        self.keys: tuple[str, ...] | None = None

    def _put(self, group: Any, name: str, value: np.ndarray) -> None:
        group.create_dataset(name, data=value, track_times=False)

    def missing(self, frames: Frames) -> list[str]:
        if self.keys is None:
            return []
        have = {"state"} if frames.state is not None else set()
        have |= set(frames.images)
        return [k for k in self.keys if k not in have]

    def add(self, ep: SourceEpisode, frames: Frames, validation: bool) -> None:
        if self.keys is None:
            self.keys = (("state",) if frames.state is not None else ()) + tuple(
                sorted(frames.images)
            )
        n = len(frames)
        first = f"demo_{len(self.demos)}"
        g = self.data.create_group(first)
        g.attrs["num_samples"] = n
        g.attrs["winnow"] = json.dumps(provenance(ep), sort_keys=True)
        self._put(g, "actions", np.asarray(frames.action, dtype=np.float64))
        success = str(ep.provenance.get("success", "")).lower() == "true"
        rewards = np.zeros(n)
        rewards[-1] = 1.0 if success else 0.0
        dones = np.zeros(n, dtype=np.int64)
        dones[-1] = 1
        self._put(g, "rewards", rewards)
        self._put(g, "dones", dones)
        obs = g.create_group("obs")
        if frames.state is not None and "state" in self.keys:
            state = np.asarray(frames.state, dtype=np.float64)
            self._put(g, "states", state)
            self._put(obs, "state", state)
        for cam in self.keys:
            if cam != "state":
                pixels = np.stack([decode_image(b) for b in frames.images[cam]])
                self._put(obs, cam.rsplit(".", 1)[-1], pixels)
        self.demos.append((first, validation))
        self.total += n
        for _ in range(ep.repeats - 1):
            name = f"demo_{len(self.demos)}"
            self.data[name] = g  # a hard link: the same data, another demo
            self.demos.append((name, validation))
            self.total += n

    def finish(self, env_name: str, split: bool) -> None:
        self.data.attrs["total"] = self.total
        self.data.attrs["env_args"] = json.dumps(
            {
                "env_name": env_name,
                "type": 0,
                "env_kwargs": {},
                "winnow": {
                    "names": self.names,
                },
            },
            sort_keys=True,
        )
        mask = self.file.create_group("mask")
        train = [n for n, v in self.demos if not v]
        valid = [n for n, v in self.demos if v]
        self._put(mask, "train", np.array(train, dtype="S"))
        if split:
            self._put(mask, "valid", np.array(valid, dtype="S"))
        self.file.close()

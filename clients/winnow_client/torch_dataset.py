"""A PyTorch `IterableDataset` over a manifest (needs torch; the rest of the client does not).

    episodes = ManifestDataset(manifest, client, normalize=True)
    loader = torch.utils.data.DataLoader(TorchEpisodes(episodes, seed=7), num_workers=4)

Each DataLoader worker takes every `num_workers`-th entry (starting at its id), so the workers
cover the manifest exactly once between them. With `shuffle=True` the order is a permutation
drawn from `seed` and the epoch (`set_epoch(k)` before each epoch): the same on every run, new
each epoch. Items are dicts of tensors: `actions`, `observations` (when present), `times_ns`,
plus `episode_id`, `dataset` and `task` strings; `transform` (e.g. an augmentation) runs on the
numpy episode first.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from winnow_client.dataset import Episode, ManifestDataset


class TorchEpisodes(IterableDataset[dict[str, Any]]):
    def __init__(
        self,
        episodes: ManifestDataset,
        *,
        seed: int = 0,
        shuffle: bool = True,
        transform: Callable[[Episode, np.random.Generator], Episode] | None = None,
    ) -> None:
        self.episodes = episodes
        self.seed = seed
        self.shuffle = shuffle
        self.transform = transform
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def order(self) -> list[int]:
        n = len(self.episodes)
        if not self.shuffle:
            return list(range(n))
        order: list[int] = np.random.default_rng([self.seed, self.epoch]).permutation(n).tolist()
        return order

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        rng = np.random.default_rng([self.seed, self.epoch, worker])
        for i in self.order()[worker::workers]:
            ep = self.episodes[i]
            if self.transform is not None:
                ep = self.transform(ep, rng)
            item: dict[str, Any] = {
                "episode_id": ep.episode_id,
                "dataset": ep.dataset,
                "task": ep.task,
                "times_ns": torch.from_numpy(ep.times_ns),
                "actions": torch.from_numpy(ep.actions),
            }
            if ep.observations is not None:
                item["observations"] = torch.from_numpy(ep.observations)
            yield item

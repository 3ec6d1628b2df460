"""Trainer side: iterate a manifest end to end (download, verify, cache, decode, normalise),
and the PyTorch adapter with worker sharding."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from winnow_client import WinnowClient
from winnow_client.dataset import ManifestDataset
from winnow_client.recorder import EpisodeRecorder

from tests.conftest import ADMIN_KEY, Live
from tests.factory import episode_bytes

SQLITE = pytest.mark.parametrize("settings", ["sqlite"], indirect=True)


def _populate(live: Live, tmp_path: Path) -> dict[str, np.ndarray]:
    """Episodes in two datasets and two encodings; returns the actions by episode id."""
    rng = np.random.default_rng(0)
    truth: dict[str, np.ndarray] = {}
    with WinnowClient(live.url, ADMIN_KEY) as c:
        for i in range(4):
            actions = rng.normal(size=(50 + i, 3))
            path = tmp_path / f"rec{i}.mcap"
            with EpisodeRecorder(path, dataset="json_set", task="pour") as rec:
                for k, a in enumerate(actions):
                    rec.action(k * 10_000_000, a)
                    rec.observation(k * 10_000_000, a[:2])
            truth[c.upload(path)["id"]] = actions
        for i in range(3):  # ROS 2 (CDR) files, decoded by mcap-ros2-support
            data = episode_bytes(40 + i, encoding="ros2", seed=i, metadata={"dataset": "ros_set"})
            truth[c.upload(data)["id"]] = np.random.default_rng(i).normal(size=(40 + i, 7))
        live.drain()
    return truth


@SQLITE
def test_a_manifest_iterates_end_to_end_with_a_verified_bounded_cache(
    live: Live, tmp_path: Path
) -> None:
    truth = _populate(live, tmp_path)
    with WinnowClient(live.url, ADMIN_KEY) as c:
        manifest = c.mix(strategy="uniform", n=14, seed=3)
        requests: list[str] = []
        c.http.event_hooks = {"request": [lambda r: requests.append(r.url.path)]}
        data = ManifestDataset(manifest, c, cache_dir=tmp_path / "cache")
        seen = list(data)
        assert len(seen) == len(data) == 14
        for ep in seen:
            assert np.array_equal(ep.actions, truth[ep.episode_id])
            assert ep.times_ns.shape[0] == ep.actions.shape[0]
        distinct = {e["sha256"] for e in manifest["entries"]}
        assert sorted(p.stem for p in (tmp_path / "cache").glob("*.mcap")) == sorted(distinct)
        assert len(requests) == len(distinct)  # each file downloaded once
        list(data)
        assert len(requests) == len(distinct)  # a second pass is served from the cache
        one = max((tmp_path / "cache").glob("*.mcap"), key=lambda p: p.stat().st_size)
        small = ManifestDataset(
            manifest, c, cache_dir=tmp_path / "small", max_cache_bytes=one.stat().st_size
        )
        list(small)
        kept = list((tmp_path / "small").glob("*.mcap"))
        assert len(kept) >= 1 and sum(p.stat().st_size for p in kept) <= one.stat().st_size
        lying = {**manifest, "entries": [{**manifest["entries"][0], "sha256": "0" * 64}]}
        with pytest.raises(ValueError, match="hashes to"):
            list(ManifestDataset(lying, c, cache_dir=tmp_path / "lying"))
        assert not list((tmp_path / "lying").glob("*"))  # the bad download is not kept


@SQLITE
def test_normalisation_uses_the_manifests_statistics(live: Live, tmp_path: Path) -> None:
    truth = _populate(live, tmp_path)
    with WinnowClient(live.url, ADMIN_KEY) as c:
        manifest = c.mix(strategy="uniform", n=8, seed=1, datasets="json_set")
        data = ManifestDataset(manifest, c, cache_dir=tmp_path / "c", normalize=True)
        stats = manifest["normalization"]["json_set"]["per_dim"]
        mean = np.array([d["mean"] for d in stats])
        std = np.array([d["std"] for d in stats])
        for ep in data:
            assert np.allclose(ep.actions * std + mean, truth[ep.episode_id])
        with pytest.raises(ValueError, match="no normalisation"):
            ManifestDataset({"entries": []}, c, normalize=True)


@SQLITE
def test_torch_adapter_shards_workers_and_is_seeded(live: Live, tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from winnow_client.torch_dataset import TorchEpisodes

    _populate(live, tmp_path)
    with WinnowClient(live.url, ADMIN_KEY) as c:
        manifest = c.mix(strategy="uniform", n=10, seed=5)
    episodes = ManifestDataset(manifest, cache_dir=tmp_path / "cache")
    # Workers need no client: fill the cache first, as a trainer's prefetch step would.
    with WinnowClient(live.url, ADMIN_KEY) as c:
        list(ManifestDataset(manifest, c, cache_dir=tmp_path / "cache"))
    ds = TorchEpisodes(episodes, seed=7)
    loader = torch.utils.data.DataLoader(ds, num_workers=2, batch_size=None)
    got = [item["episode_id"] for item in loader]
    assert Counter(got) == Counter(e["episode_id"] for e in manifest["entries"])  # each once
    first = [item["episode_id"] for item in ds]
    assert first == [item["episode_id"] for item in TorchEpisodes(episodes, seed=7)]
    ds.set_epoch(1)
    assert [item["episode_id"] for item in ds] != first or len(set(first)) == 1
    item = next(iter(ds))
    assert item["actions"].dtype == torch.float64 and item["actions"].ndim == 2

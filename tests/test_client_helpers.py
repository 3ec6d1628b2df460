"""Client-side helpers: the robot's episode recorder, augmentations, the scaling-law fit."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest
from winnow_client import WinnowClient
from winnow_client.augment import (
    action_noise,
    color_jitter,
    random_crop,
    relabel_goal,
    temporal_subsample,
)
from winnow_client.recorder import EpisodeRecorder
from winnow_client.scaling import fit_power_law

from tests.conftest import ADMIN_KEY, Live


@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_a_recorded_episode_uploads_and_scores(live: Live, tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap"
    t = np.arange(120) * 20_000_000
    with EpisodeRecorder(path, dataset="recorded", task="wave", success=True) as rec:
        for i, ts in enumerate(t):
            rec.action(int(ts), [np.sin(i / 10), np.cos(i / 10)])
            rec.observation(int(ts), [i / 120])
        assert not path.exists()  # only the .part file until the close
    with pytest.raises(RuntimeError), EpisodeRecorder(tmp_path / "bad.mcap", dataset="x") as bad:
        bad.action(0, [1.0])
        raise RuntimeError("the robot faulted")
    assert not list(tmp_path.glob("bad.mcap*"))  # an aborted episode leaves nothing
    with WinnowClient(live.url, ADMIN_KEY) as c:
        up = c.upload(path)
        live.drain()
        ep = c.episode(up["id"])
    assert (ep["dataset"], ep["task"], ep["success"], ep["status"]) == (
        "recorded",
        "wave",
        True,
        "scored",
    )
    assert ep["metrics"]["length"]["value"] == 120
    assert ep["actions"] is not None and len(ep["actions"]) == 2


def test_augmentations_keep_shapes_and_their_documented_statistics() -> None:
    rng = np.random.default_rng(0)
    actions = np.column_stack([np.sin(np.linspace(0, 20, 20_000)), np.zeros(20_000)])
    noisy = action_noise(actions, 0.5, np.random.default_rng(1))
    assert noisy.shape == actions.shape
    assert np.allclose(noisy.mean(axis=0), actions.mean(axis=0), atol=0.02)
    assert np.var(noisy[:, 0]) == pytest.approx(np.var(actions[:, 0]) * 1.25, rel=0.05)
    assert np.array_equal(noisy[:, 1], actions[:, 1])  # a still dimension gets no noise
    t = np.arange(1000, dtype=np.int64) * 10
    ts, vs = temporal_subsample(t, actions[:1000], 4, rng)
    assert vs.shape[1] == 2 and len(ts) == len(vs) in (250,)
    assert np.all(np.diff(ts) == 40)
    img = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    jittered = color_jitter(img, np.random.default_rng(2))
    assert jittered.shape == img.shape and jittered.dtype == np.uint8
    assert not np.array_equal(jittered, img)
    assert np.array_equal(color_jitter(img, np.random.default_rng(2)), jittered)  # seeded
    crop = random_crop(img, (32, 40), rng)
    assert crop.shape == (32, 40, 3)
    with pytest.raises(ValueError):
        random_crop(img, (64, 64), rng)
    aliases = {"pick up the cup": ["grab the cup", "lift the mug"]}
    drawn = {relabel_goal("pick up the cup", aliases, rng) for _ in range(50)}
    assert drawn == {"pick up the cup", "grab the cup", "lift the mug"}
    assert relabel_goal("wave", aliases, rng) == "wave"


def test_power_law_fit_recovers_the_exponent_with_a_confidence_interval() -> None:
    sizes = np.array([1e3, 3e3, 1e4, 3e4, 1e5, 3e5])
    rng = np.random.default_rng(0)
    perf = 0.02 * sizes**0.3 * np.exp(rng.normal(0, 0.02, sizes.size))
    fit = fit_power_law(sizes, perf)
    assert fit.ci95[0] < 0.3 < fit.ci95[1] and fit.ci95[1] - fit.ci95[0] < 0.1
    assert fit.exponent == pytest.approx(0.3, abs=0.03) and fit.r2 > 0.99
    assert fit.predict(1e6) == pytest.approx(0.02 * 1e6**0.3, rel=0.2)
    exact = fit_power_law([10, 100, 1000], [1, 2, 4])
    assert exact.exponent == pytest.approx(np.log10(2)) and exact.points == 3
    with pytest.raises(ValueError):
        fit_power_law([1, 2], [1, 2])
    with pytest.raises(ValueError):
        fit_power_law([1, 2, 0], [1, 2, 3])


def test_client_installs_without_the_server(tmp_path: Path) -> None:
    """The client's declared dependencies are httpx, numpy, mcap and pyyaml (rosbag2 folders);
    it imports no server code."""
    import ast

    root = Path(__file__).resolve().parents[1] / "clients" / "winnow_client"
    for source in root.glob("*.py"):
        tree = ast.parse(source.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith(("service", "tests")), f"{source.name}: {name}"
    text = (root.parent / "pyproject.toml").read_text()
    assert 'dependencies = ["httpx>=0.27", "numpy>=1.26", "mcap>=1.2", "pyyaml>=6"]' in text
    assert httpx.__name__ == "httpx"

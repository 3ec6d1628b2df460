"""Observations that start late or stop early against the actions: a topic the recorder
discovered late, a joint-state driver that crashed mid-episode. Inside either stream nothing
is missing, so no gap rule sees it; the actions past the edge have no observation of their own.
Files as `ros2 bag record` writes them (tests/realistic.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest

from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.scoring.core import score
from service.scoring.policy import Policy
from service.scoring.registry import Context
from tests import realistic
from tests.conftest import Live
from tests.factory import OCTET, reasons, smooth

LIMITS = Limits(64 << 20, 64 << 20)
CMD, JS = "trajectory_msgs/msg/JointTrajectory", "sensor_msgs/msg/JointState"
N = 250  # 5 s at 50 Hz


def _bag(obs_rows: int = N, obs_first: int = 0, times: Any = None, seed: int = 0) -> bytes:
    arm = smooth(N + obs_first, 6, seed=seed)
    return realistic.ros2_episode(
        [
            ("/arm/command", CMD, arm[:N]),
            ("/joint_states", JS, arm[obs_first : obs_first + obs_rows]),
        ],
        metadata={"dataset": "edges", "task": "stack the cups", "success": "true"},
        times=times,
        first={"/joint_states": obs_first},
    )


def _scored(
    tmp_path: Path, data: bytes, clock: str | None = None, policy: Policy | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    path = tmp_path / "e.mcap"
    path.write_bytes(data)
    mapping = {
        "action": TopicMapping("/arm/command", clock=clock),
        "observation": TopicMapping("/joint_states"),
    }
    result = score(
        decode_episode(path, mapping, LIMITS), Context("e", "stack", True, policy or Policy())
    )
    return {f.reason: f for f in result.flags}, result.metrics


def test_a_driver_that_crashed_mid_episode_is_flagged(tmp_path: Path) -> None:
    flags, metrics = _scored(tmp_path, _bag(obs_rows=150))
    assert set(flags) == {"observation_early_stop"}
    flag = flags["observation_early_stop"]
    assert flag.value == pytest.approx(2.0) and flag.threshold == 1.0
    assert "stops 2.0 s before the last action" in flag.detail
    assert "the last 100 of 250 actions have no observation newer than it" in flag.detail
    assert metrics["obs_end_lead_s"] == pytest.approx(2.0)
    assert metrics["obs_start_lag_s"] == 0.0


def test_a_topic_discovered_late_is_flagged(tmp_path: Path) -> None:
    flags, metrics = _scored(tmp_path, _bag(obs_rows=N - 100, obs_first=100))
    assert set(flags) == {"observation_late_start"}
    assert (
        "starts 2.0 s after the first action: the first 100 of 250 actions"
        in flags["observation_late_start"].detail
    )
    assert metrics["obs_end_lead_s"] == 0.0


def test_clean_edges_small_lags_and_the_policy(tmp_path: Path) -> None:
    flags, metrics = _scored(tmp_path, _bag())
    assert flags == {} and metrics["obs_start_lag_s"] == 0.0 == metrics["obs_end_lead_s"]
    flags, _ = _scored(tmp_path, _bag(obs_rows=N - 40, obs_first=40))  # 0.8 s: within 1 s
    assert flags == {}
    flags, _ = _scored(
        tmp_path, _bag(obs_rows=N - 40, obs_first=40), policy=Policy(observation_edge_seconds=0.5)
    )
    assert set(flags) == {"observation_late_start"}


def test_roles_on_different_clocks_are_compared_on_one(tmp_path: Path) -> None:
    """The arm's computer stamps its commands 3 s behind the recorder's clock (no time sync),
    and the commands are timed by those stamps: on their own clocks the two streams are 3 s
    apart, which is not a late start."""
    skewed = _bag(times=lambda i: realistic.T0 + 3_000_000_000 + i * realistic.DT)
    flags, metrics = _scored(tmp_path, skewed, clock="header.stamp")
    assert flags == {}
    assert metrics["obs_start_lag_s"] == pytest.approx(0.0, abs=1e-6)


def test_the_flags_reach_curators(live: Live, api: httpx.Client) -> None:
    r = api.put(
        "/datasets/edges/config",
        json={"action_topic": "/arm/command", "observation_topic": "/joint_states"},
    )
    assert r.status_code == 200, r.text
    clean = [
        api.post("/episodes", content=_bag(seed=s), headers=OCTET).json()["id"] for s in range(3)
    ]
    crashed = api.post("/episodes", content=_bag(obs_rows=150, seed=9), headers=OCTET).json()["id"]
    live.drain()
    assert all(reasons(api, e) == {} for e in clean)
    assert set(reasons(api, crashed)) == {"observation_early_stop"}
    texts = api.get("/flags/reasons").json()
    assert "crashed" in str(texts)
    mix = api.get("/mix", params={"datasets": "edges", "n": 10}).json()
    assert mix["datasets"]["edges"]["excluded"] == {"observation_early_stop": 1}

"""Streams that teleport in one step: a teleop device that reconnected, an IK solution that
flipped elbow up to elbow down, an encoder that read garbage for one message. Finite, in
range, one spike in thousands of steps: nothing flagged them."""

from __future__ import annotations

from pathlib import Path

import httpx
import numpy as np
import pytest

from service.scoring import jumps
from tests import realistic
from tests.conftest import Live
from tests.factory import OCTET, reasons

HZ = 50
JS = "sensor_msgs/msg/JointState"


def _reach(n: int = 600, dims: int = 6, seed: int = 0) -> np.ndarray:
    """A smooth demonstration: each joint eases between two poses."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n)[:, None]
    ease = 10 * s**3 - 15 * s**4 + 6 * s**5
    a, b = rng.uniform(-1, 1, dims), rng.uniform(-1, 1, dims)
    return a + (b - a) * ease + rng.normal(0, 1e-4, (n, dims))


def _t(n: int, hz: float = HZ) -> np.ndarray:
    return (np.arange(n) * 1e9 / hz).astype(np.int64)


NAMES = tuple(realistic.JOINTS[:6])


def test_an_ik_flip_is_found_where_and_how_large_it_is() -> None:
    x = _reach()
    x[350:, 2] += 1.2  # elbow up to elbow down: the elbow jumps and stays
    jump = jumps.largest_jump(x, _t(len(x)), NAMES)
    assert jump is not None and (jump.dim, jump.name, jump.step) == (2, "elbow", 350)
    assert jump.at_s == pytest.approx(350 / HZ) and jump.size == pytest.approx(1.2, abs=0.02)
    share, detail = jumps.judge("observations", x, _t(len(x)), NAMES, None, 0.25)
    assert share == jump.share and detail is not None
    assert detail.startswith("the observations jump in one step at 7.00 s: elbow moves 1.2")


def test_one_garbage_reading_is_a_jump() -> None:
    x = _reach()
    x[200, 4] = x[200, 4] + 0.9 * (np.ptp(x[:, 4]) + 0.5)  # one message out and back
    assert jumps.largest_jump(x, _t(len(x)), NAMES) is not None


@pytest.mark.parametrize(
    "case",
    ["smooth", "random walk", "slow rate", "gripper", "switch", "across a pause", "short"],
)
def test_what_is_not_a_jump(case: str) -> None:
    x, t, names, switches = _reach(), _t(600), NAMES, None
    if case == "random walk":
        x = np.cumsum(np.random.default_rng(1).normal(0, 0.02, (600, 6)), axis=0)
    elif case == "slow rate":  # 5 Hz: a fast reach is a few large steps, as every step is
        x, t = _reach(15 * 5), _t(15 * 5, 5)
        x[30:34] = x[30:34] + np.linspace(0, 0.5, 4)[:, None]
        x[34:] += 0.5
    elif case == "gripper":  # a trigger squeezed at once, as a continuous command
        x = np.column_stack([x[:, :5], np.r_[np.zeros(300), np.linspace(0.07, 0.08, 300)]])
        names = (*NAMES[:5], "gripper")
    elif case == "switch":
        x[:, 5] = np.r_[np.zeros(300), np.ones(300)]
        switches = np.array([False] * 5 + [True])
    elif case == "across a pause":  # 2 s without a message; the arm moved meanwhile
        t = t.copy()
        t[300:] += 2_000_000_000
        x[300:, 1] += 1.0
    elif case == "short":
        x, t = x[:12], t[:12]
        x[6:, 0] += 5
    assert jumps.largest_jump(x, t, names, switches) is None
    _, detail = jumps.judge("actions", x, t, names, switches, 0.25)
    assert detail is None, detail


def _direct(x: np.ndarray, t: np.ndarray) -> float:
    """The rule read straight off its definition, sorting every dimension's steps."""
    step = np.abs(np.diff(x, axis=0))
    dt = np.diff(t)
    step[dt > jumps.PAUSE_FACTOR * np.median(dt)] = 0.0
    step[~np.isfinite(step)] = 0.0
    finite = np.where(np.isfinite(x), x, np.nan)
    span = np.nanmax(finite, axis=0) - np.nanmin(finite, axis=0)
    usual = np.maximum(np.percentile(step, 99, axis=0), 1e-12)
    share = np.where(step / usual > jumps.JUMP_RATIO, step / np.where(span > 0, span, np.inf), 0)
    return float(share.max())


@pytest.mark.parametrize("seed", range(40))
def test_the_sort_free_bound_never_changes_the_answer(seed: int) -> None:
    """Most dimensions skip the percentile by a bound on it; the answer must be the one the
    direct rule gives, on streams built to sit near the bound: spikes of every size, long
    rests with one move, constant dimensions, NaNs, pauses."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 400))
    x = _reach(n, 6, seed)
    t = _t(n)
    for d in range(6):
        kind = rng.integers(6)
        if kind == 0:  # one spike of a random size
            x[rng.integers(n), d] += rng.uniform(0, 2) * rng.choice([1e-3, 1e-1, 1])
        elif kind == 1:  # at rest but for one step, whose size decides
            x[:, d] = np.r_[np.zeros(n // 2), np.full(n - n // 2, rng.uniform(0, 1))]
            x[:, d] += rng.normal(0, rng.choice([0, 1e-4, 1e-2]), n)
        elif kind == 2:
            x[:, d] = 0.5
        elif kind == 3:
            x[rng.integers(n, size=3), d] = np.nan
        elif kind == 4:  # a few steps, each a few times the others
            x[rng.integers(n, size=int(rng.integers(1, 8))), d] += rng.uniform(0, 0.05)
    if seed % 5 == 0:
        t = t.copy()
        t[n // 3 :] += 10**9
    jump = jumps.largest_jump(x, t, ("a", "b", "c", "d", "e", "f"))
    assert (0.0 if jump is None else jump.share) == pytest.approx(_direct(x, t), rel=1e-12)


@pytest.mark.parametrize("settings", ["sqlite"], indirect=True)
def test_an_episode_whose_state_teleports_is_flagged(live: Live, api: httpx.Client) -> None:
    """ROS 2 bags as `ros2 bag record` writes them: joint states at 50 Hz; in one the
    driver's IK flipped the elbow halfway through."""
    api.put("/datasets/arm/config", json={"action_topic": "/joint_states"}).raise_for_status()
    ids = []
    for i in range(4):
        rows = _reach(seed=i)
        if i == 2:
            rows[350:, 2] += 1.2
        data = realistic.ros2_episode([("/joint_states", JS, rows)], metadata={"dataset": "arm"})
        r = api.post("/episodes", content=data, headers=OCTET)
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    live.drain()
    flagged = [i for i in ids if "discontinuity" in reasons(api, i)]
    assert flagged == [ids[2]]
    flag = reasons(api, ids[2])["discontinuity"]
    assert flag["threshold"] == 0.25 and "elbow moves 1.2" in flag["detail"]
    ep = api.get(f"/episodes/{ids[0]}").json()
    assert ep["metrics"]["jump_share"]["value"] == 0.0


def test_both_streams_jumping_is_one_flag_that_names_both(tmp_path: Path) -> None:
    from service.mcapio.decode import TopicMapping, decode_episode
    from service.mcapio.reader import Limits
    from service.scoring.core import score
    from service.scoring.policy import Policy
    from service.scoring.registry import Context

    rows = _reach()
    rows[350:, 2] += 1.2
    path = tmp_path / "e.mcap"
    path.write_bytes(
        realistic.ros2_episode([("/cmd", JS, rows), ("/joint_states", JS, rows + 0.01)])
    )
    mapping = {"action": TopicMapping("/cmd"), "observation": TopicMapping("/joint_states")}
    ep = decode_episode(path, mapping, Limits(1 << 26, 1 << 26))
    flags = score(ep, Context("e", "pick", True, Policy())).flags
    jumped = [f for f in flags if f.reason == "discontinuity"]
    assert len(jumped) == 1
    assert "the actions jump" in jumped[0].detail and "; the observations jump" in jumped[0].detail
    assert jumped[0].detail.count("IK solution") == 1  # why, once

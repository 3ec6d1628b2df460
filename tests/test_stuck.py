"""A joint whose reading holds still while its command sweeps on (service/scoring/stuck.py),
in files as `ros2 bag record` writes them: a trajectory controller's commands and the arm's
`/joint_states`, names shared."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.scoring.core import score
from service.scoring.policy import Policy
from service.scoring.registry import Context
from tests import realistic

LIMITS = Limits(64 << 20, 64 << 20)
CMD, JS, ARRAY = (
    "trajectory_msgs/msg/JointTrajectory",
    "sensor_msgs/msg/JointState",
    "std_msgs/msg/Float64MultiArray",
)
N = 250  # 5 s at 50 Hz
JOINTS = realistic.JOINTS  # six arm joints and a gripper


def _motion() -> np.ndarray:
    t = np.linspace(0, 5, N)[:, None]
    return 0.5 * np.sin(t * np.linspace(0.5, 1.5, 7)) + np.linspace(0, 0.3, 7)


def _scored(
    tmp_path: Path, command: np.ndarray, reading: np.ndarray, schema: str = CMD, **policy: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    path = tmp_path / "e.mcap"
    path.write_bytes(
        realistic.ros2_episode([("/arm/command", schema, command), ("/joint_states", JS, reading)])
    )
    mapping = {"action": TopicMapping("/arm/command"), "observation": TopicMapping("/joint_states")}
    result = score(
        decode_episode(path, mapping, LIMITS), Context("e", "stack", True, Policy(**policy))
    )
    return {f.reason: f for f in result.flags}, result.metrics


def test_a_joint_whose_reading_stops_while_its_command_goes_on_is_flagged(tmp_path: Path) -> None:
    command = _motion()
    reading = command - 0.01  # the arm follows 0.01 rad behind
    reading[100:220, 2] = reading[100, 2]  # the elbow's encoder repeats its last value
    flags, metrics = _scored(tmp_path, command, reading)
    # When the encoder recovers, the reading jumps to where the elbow went: a discontinuity.
    assert set(flags) == {"stuck_joint", "discontinuity"}
    assert "at 4.40 s: elbow moves" in flags["discontinuity"].detail
    flag = flags["stuck_joint"]
    assert flag.value == 2.38 and flag.threshold == 2.0
    assert flag.detail.startswith(f"observation /joint_states: elbow holds {reading[100, 2]:.4g}")
    assert "for 2.4 s from 2.0 s while its command moves" in flag.detail
    assert metrics["stuck_joint_s"] == 2.38


def test_what_is_not_a_stuck_joint(tmp_path: Path) -> None:
    command = _motion()
    clean = command - 0.01
    flags, metrics = _scored(tmp_path, command, clean)
    assert flags == {} and metrics["stuck_joint_s"] == 0.0
    # A gripper closed on a cup holds still while its command squeezes on: a grasp.
    grasp = clean.copy()
    grasp[100:, 6] = grasp[100, 6]
    assert _scored(tmp_path, command, grasp)[0] == {}
    # A joint held still (a quantised encoder) while its command only jitters.
    still, held = command.copy(), clean.copy()
    still[:, 4] = held[:, 4] = np.minimum(np.linspace(0, 1, N), 0.2)  # moves, then holds
    still[50:, 4] += np.random.default_rng(1).normal(0, 1e-3, N - 50)
    assert "stuck_joint" not in _scored(tmp_path, still, held)[0]
    # The whole state stream stalls (its driver repeats one message): frozen_stream says so.
    stalled = clean.copy()
    stalled[100:220] = stalled[100]
    flags, _ = _scored(tmp_path, command, stalled)
    assert "frozen_stream" in flags and "stuck_joint" not in flags


def test_unnamed_commands_pair_by_position_only_for_absolute_targets(tmp_path: Path) -> None:
    command = _motion()
    reading = command - 0.01
    reading[100:220, 2] = reading[100, 2]
    flags, _ = _scored(tmp_path, command, reading, schema=ARRAY)  # data[i]: no names to pair
    assert set(flags) == {"discontinuity"}  # its recovery, seen on its own
    flags, _ = _scored(tmp_path, command, reading, schema=ARRAY, action_kind="absolute")
    assert set(flags) == {"stuck_joint", "discontinuity"}
    assert "elbow holds" in flags["stuck_joint"].detail

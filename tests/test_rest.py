"""A robot at rest before and after its demonstration is trimmed (the keep range), not a frozen
stream: a LeRobot-style arm's encoders and its leader arm's are quantised (4096 ticks a
turn), so a still robot reads exactly the same value step after step. A pause inside the
demonstration, or a stream that stops while the other moves, is still flagged."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.test_stuck import N, _motion, _scored

TICK = 2 * np.pi / 4096


def _quantised(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.round(x / TICK) * TICK
    return out


def _resting(head: int, tail: int) -> np.ndarray:
    """The motion with the robot still for `head` steps before it and `tail` after."""
    move = _motion()
    still = np.concatenate([np.repeat(move[:1], head, 0), move[head : N - tail]])
    return np.concatenate([still, np.repeat(still[-1:], tail, 0)])


def test_a_robot_at_rest_before_and_after_is_not_frozen(tmp_path: Path) -> None:
    command = _quantised(_resting(60, 60))  # 1.2 s still at each end
    reading = _quantised(_resting(60, 60) - 0.01)
    flags, metrics = _scored(tmp_path, command, reading, frozen_seconds=1.0)
    assert "frozen_stream" not in flags
    assert metrics["frozen_s"] > 1.0  # over the whole stream, as before
    assert metrics["frozen_kept_s"] < 1.0
    assert metrics["keep_start"] == 59 and metrics["keep_end"] == 190


def test_a_pause_inside_the_demonstration_is_still_frozen(tmp_path: Path) -> None:
    command, reading = _quantised(_resting(0, 0)), _quantised(_resting(0, 0) - 0.01)
    command[100:170] = command[100]  # the operator lets go of the leader arm for 1.4 s
    reading[100:170] = reading[100]
    flags, _ = _scored(tmp_path, command, reading, frozen_seconds=1.0)
    assert flags["frozen_stream"].detail == (
        "the action stream stops changing for 1.4 s (the policy allows 1 s)"
    )
    # The arm's state stops while its commands go on: frozen, whatever the ends do.
    command, reading = _quantised(_resting(40, 40)), _quantised(_resting(40, 40) - 0.01)
    reading[100:180] = reading[100]
    flags, _ = _scored(tmp_path, command, reading, frozen_seconds=1.0)
    assert "observation stream stops changing for 1.6 s" in flags["frozen_stream"].detail

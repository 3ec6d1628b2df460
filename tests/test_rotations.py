"""Orientation quaternions read as one continuous rotation (winnow_client.rotations)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from winnow_client.rotations import continuous, one_hemisphere, quaternion_groups, unwrap_angles

POSE = [*(f"position.{c}" for c in "xyz"), *(f"orientation.{c}" for c in "xyzw")]


def _turning(n: int = 300, canonical: bool = True) -> np.ndarray:
    """A wrist turning 270° about z while tilting: kept at w ≥ 0 its sign flips past 180°."""
    angles = np.column_stack(
        [0.2 * np.sin(np.linspace(0, 3, n)), np.zeros(n), np.linspace(0, 1.5 * np.pi, n)]
    )
    q = Rotation.from_euler("xyz", angles).as_quat(canonical=canonical)
    return np.column_stack([np.linspace(0, 0.3, n), np.zeros((n, 2)), q])


def test_quaternions_are_found_by_their_names() -> None:
    assert quaternion_groups(POSE) == [("orientation", [3, 4, 5, 6])]
    assert quaternion_groups(["x", "y", "z", "w"]) == [("", [0, 1, 2, 3])]
    assert quaternion_groups(["rot.w", "rot.x", "rot.y", "rot.z", "grip"]) == [
        ("rot", [0, 1, 2, 3])
    ]
    assert quaternion_groups(["a.x", "a.y", "b.z", "b.w"]) == []
    assert quaternion_groups(["data[0]", "data[1]", "data[2]", "data[3]"]) == []


def test_a_sign_flip_is_read_as_the_same_rotation() -> None:
    flipping, smooth = _turning(), _turning(canonical=False)
    steps = np.abs(np.diff(flipping[:, 3:], axis=0)).max()
    assert steps > 1.9  # as recorded: a jump of ~2 in a component
    out, (note,) = one_hemisphere(POSE, flipping)
    assert np.abs(np.diff(out[:, 3:], axis=0)).max() < 0.05
    # The same rotations: each row is ± the recorded one, and the first keeps its sign.
    dots = np.einsum("ij,ij->i", out[:, 3:], flipping[:, 3:])
    np.testing.assert_allclose(np.abs(dots), 1.0)
    np.testing.assert_array_equal(out[0], flipping[0])
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", out[:, 3:], smooth[:, 3:])), 1.0)
    np.testing.assert_array_equal(out[:, :3], flipping[:, :3])  # positions untouched
    assert "orientation.x/y/z/w" in note and "flips 1 time " in note and "(first at step" in note
    assert np.abs(np.diff(flipping[:, 3:], axis=0)).max() > 1.9  # the input is not modified


def test_rows_with_nan_are_skipped_and_the_chain_goes_on() -> None:
    v = _turning()
    v[150:153, 4] = np.nan
    out, notes = one_hemisphere(POSE, v)
    assert len(notes) == 1
    assert np.isnan(out[150:153, 4]).all()
    finite = np.isfinite(out).all(axis=1)
    q = out[finite, 3:]
    assert (np.einsum("ij,ij->i", q[1:], q[:-1]) > 0).all()


def test_what_is_not_a_unit_quaternion_or_does_not_flip_is_left_as_it_is() -> None:
    v = _turning()
    scaled = v.copy()
    scaled[:, 3:] *= 3  # xyzw that are not a rotation
    out, notes = one_hemisphere(POSE, scaled)
    assert out is scaled and notes == []
    smooth = _turning(canonical=False)
    out, notes = one_hemisphere(POSE, smooth)
    assert out is smooth and notes == []
    assert one_hemisphere(POSE, v[:1])[1] == []
    assert one_hemisphere(POSE[:5], v[:, :5])[1] == []


def _wrap(x: np.ndarray, half: float = np.pi, centred: bool = True) -> np.ndarray:
    turn = 2 * half
    return (x + half) % turn - half if centred else x % turn


@pytest.mark.parametrize(
    ("half", "centred"), [(np.pi, True), (np.pi, False), (180.0, True), (180.0, False)]
)
def test_a_wrapped_angle_is_read_unwrapped(half: float, centred: bool) -> None:
    """A continuous joint turning 2.5 times, reported within one turn (−π…π or 0…2π, or the
    same in degrees), beside a joint that never wraps."""
    n = 400
    scale = half / np.pi
    turning = np.linspace(0.3, 0.3 + 5 * np.pi, n) * scale
    other = np.sin(np.linspace(0, 4, n)) * scale
    recorded = np.column_stack([_wrap(turning, half, centred), other])
    out, (note,) = unwrap_angles(["wrist_3", "elbow"], recorded)
    np.testing.assert_allclose(np.diff(out[:, 0]), np.diff(turning), atol=1e-9)
    np.testing.assert_array_equal(out[:, 1], other)
    assert out[0, 0] == recorded[0, 0]  # the first step keeps its value
    assert note.startswith("wrist_3: an angle that wraps around ") and "read unwrapped" in note


def test_a_roll_near_half_a_turn_is_read_without_its_wraps() -> None:
    """A top-down gripper's roll in Euler angles (DROID-style end-effector states): it sits
    near ±π and crosses it back and forth."""
    rng = np.random.default_rng(4)
    roll = np.pi + np.cumsum(rng.normal(0, 0.01, 500))
    out, (note,) = continuous(["roll", "pitch"], np.column_stack([_wrap(roll), np.zeros(500)]))
    np.testing.assert_allclose(np.diff(out[:, 0]), np.diff(roll), atol=1e-9)
    assert "wraps around" in note


def test_a_jump_that_is_not_a_wrap_is_left_as_recorded() -> None:
    x = np.sin(np.linspace(0, 3, 200))
    glitch = x.copy()
    glitch[100] = -3.1  # within one turn, but from mid-range: a glitch, not a wrap
    out, notes = unwrap_angles(["a"], glitch[:, None])
    assert notes == [] and out[100, 0] == -3.1
    switch = np.where(np.arange(200) % 50 < 25, -3.0, 3.0)[:, None]  # a bang-bang command
    out, notes = unwrap_angles(["s"], switch + np.random.default_rng(1).normal(0, 0.01, (200, 1)))
    assert notes == []
    wide = np.column_stack([np.where(np.arange(200) % 50 < 25, -5.0, 5.0)])  # beyond one turn
    out, notes = unwrap_angles(["b"], wide)
    assert notes == [] and out is wide
    v = np.column_stack([_wrap(np.linspace(0, 4 * np.pi, 300))])
    v[120] = np.nan
    out, notes = unwrap_angles(["c"], v)
    assert len(notes) == 1 and np.isnan(out[120, 0])
    assert (np.abs(np.diff(out[np.isfinite(out[:, 0]), 0])) < 0.1).all()

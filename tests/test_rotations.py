"""Orientation quaternions read as one continuous rotation (winnow_client.rotations)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from winnow_client.rotations import one_hemisphere, quaternion_groups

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

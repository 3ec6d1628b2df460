"""Messages to float vectors, joint-state topics assembled by joint name, orientations as
continuous rotations: the rules live in `winnow_client.vectors`, `.joints` and `.rotations`,
shared with the client so a trainer reads exactly the vectors the server scored. This module
is the server's name for them."""

from __future__ import annotations

from winnow_client.join import DEFAULT_FILL, clock_offset, join, offset_note, on_clock
from winnow_client.joints import Names, by_name, by_name_needed, joint_names, named_by_joints
from winnow_client.layout import arranged, without
from winnow_client.rotations import continuous
from winnow_client.vectors import (
    default_for,
    describe_rule,
    explain,
    fields_of,
    is_clock,
    select,
    suspicious_dims,
    time_parts,
    vector,
)

__all__ = [
    "DEFAULT_FILL",
    "Names",
    "arranged",
    "by_name",
    "by_name_needed",
    "clock_offset",
    "continuous",
    "default_for",
    "describe_rule",
    "explain",
    "fields_of",
    "is_clock",
    "join",
    "joint_names",
    "named_by_joints",
    "offset_note",
    "on_clock",
    "select",
    "suspicious_dims",
    "time_parts",
    "vector",
    "without",
]

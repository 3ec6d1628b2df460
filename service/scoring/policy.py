"""A dataset's quality policy: the thresholds and declarations its flags are judged by."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, model_validator


class Policy(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    min_length: int = Field(10, ge=0, description="fewer steps: `too_short` (course default 10)")
    max_length: int | None = Field(
        None, ge=1, description="more steps: `too_long`; null disables (the course used 1000)"
    )
    success_only: bool = Field(False, description="flag failed episodes `failed_episode`")
    keep_failed_fraction: float = Field(
        0.0, ge=0, le=1, description="with success_only, a seeded share of failures to keep"
    )
    jerk_threshold: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="absolute per-step jerk above which `high_jerk` is set",
    )
    action_low: list[FiniteFloat] | None = Field(None, description="declared lower action bounds")
    action_high: list[FiniteFloat] | None = Field(None, description="declared upper action bounds")
    action_kind: Literal["delta", "absolute"] = Field(
        "delta", description="`absolute`: actions are joint targets, compared with the state"
    )
    outlier_rule: Literal["sigma", "mad"] = Field(
        "sigma", description="length outliers: > 3σ from the mean (course) or > 3.5 robust z (MAD)"
    )
    jerk_outlier_ratio: float | None = Field(
        1.25,
        ge=1,
        allow_inf_nan=False,
        description="a `jerk_outlier` is above the other baseline episodes' mean + 2σ *and* "
        "at least this many times their mean: where every episode's jerk is within a few "
        "percent (a sensor's noise), 2σ alone flagged clean episodes 6 % above the mean; "
        "null: the course's mean + 2σ alone",
    )
    frozen_seconds: float = Field(
        2.0,
        gt=0,
        allow_inf_nan=False,
        description="a stream unchanged longer than this: `frozen_stream`",
    )
    jump_fraction: float | None = Field(
        0.25,
        gt=0,
        le=1,
        allow_inf_nan=False,
        description="one step moving a continuous dimension by more than this share of its "
        "range in the episode, and over 10× its 99th-percentile step: `discontinuity` "
        "(a teleop device that reconnected, an IK flip, an encoder glitch); null disables",
    )
    observation_edge_seconds: float = Field(
        1.0,
        gt=0,
        allow_inf_nan=False,
        description="observations starting this much after the first action, or stopping this "
        "much before the last (or 2 of their intervals, when longer): "
        "`observation_late_start`, `observation_early_stop`",
    )
    camera_frozen_seconds: float = Field(
        1.0,
        gt=0,
        allow_inf_nan=False,
        description="a camera image unchanged this long: `camera_frozen`",
    )
    camera_bad_seconds: float = Field(
        1.0,
        gt=0,
        allow_inf_nan=False,
        description="dark, blown-out, flat or blurred camera frames (or depth frames mostly "
        "without returns) for this long: `camera_dark`, `camera_saturated`, "
        "`camera_low_contrast`, `camera_blurred`, `camera_depth_holes`",
    )
    camera_edge_seconds: float = Field(
        1.0,
        ge=0,
        allow_inf_nan=False,
        description="a camera starting this much after the first action, or stopping this "
        "much before the last: `camera_late_start`, `camera_early_stop`",
    )
    max_abs_value: float | None = Field(
        1e6,
        gt=0,
        allow_inf_nan=False,
        description="any action or observation value of larger magnitude: `out_of_range` "
        "(uninitialised buffers, unit bugs, runaway integrators); null disables",
    )
    bounds_margin: float = Field(
        0.5,
        ge=0,
        allow_inf_nan=False,
        description="with declared action bounds, an action beyond them by more than this "
        "share of the range: `out_of_range`",
    )
    gap_factor: float = Field(
        10.0,
        gt=1,
        allow_inf_nan=False,
        description="a pause between two messages of a stream longer than this many median "
        "intervals: `timing_gap`",
    )
    max_gap_s: float | None = Field(
        None,
        gt=0,
        allow_inf_nan=False,
        description="instead of gap_factor: a fixed longest allowed pause, in seconds",
    )
    max_duplicate_stamp_fraction: float = Field(
        0.05,
        ge=0,
        le=1,
        allow_inf_nan=False,
        description="a stream whose share of messages carrying the log time of the one before "
        "is above this: `duplicate_stamps` (messages logged twice, or a writer that never set "
        "log_time)",
    )
    clock_jump_s: float = Field(
        60.0,
        gt=0,
        allow_inf_nan=False,
        description="a jump in log time larger than this splits the clock: `clock_jump`, and "
        "duration and rate are measured without the stray messages",
    )

    @model_validator(mode="after")
    def _bounds(self) -> Policy:
        lo, hi = self.action_low, self.action_high
        if (lo is None) != (hi is None):
            raise ValueError("action_low and action_high go together")
        if lo is not None and hi is not None:
            if len(lo) != len(hi):
                raise ValueError("action_low and action_high differ in length")
            if any(a >= b for a, b in zip(lo, hi, strict=True)):
                raise ValueError("every action_low must be below its action_high")
        if self.max_length is not None and self.max_length < self.min_length:
            raise ValueError("max_length is below min_length")
        return self

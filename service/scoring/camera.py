"""The built-in `camera` scorer: the health of each camera stream, from the samples the
adapter took (service/mcapio/cameras.py). Pure numpy over small grayscale frames.

Per camera: frame rate and jitter, the longest gap, a late start or early stop against the
action stream, frozen stretches (consecutive samples that do not change), dark, saturated and
low-contrast frames, blurred stretches (sharpness — the variance of the Laplacian — far below
the camera's own median in this episode: lenses and scenes differ, so a camera is judged
against itself), and frames that do not decode. A depth camera is judged on what depth can
show: frozen stretches and stretches where most of the image has no return. A camera's flags
name it and the time range.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from service.mcapio.decode import DecodedEpisode
from service.scoring import metrics as m
from service.scoring.policy import Policy
from service.scoring.registry import Context, Flag, Scorer, ScoreResult

VERSION = "2"
DARK, BRIGHT, FLAT = 0.08 * 255, 0.92 * 255, 0.02 * 255  # mean levels and a std floor
STILL = 0.5  # mean absolute difference (gray levels) below which two samples are one image
BLUR_RATIO = 0.2  # sharpness below this share of the camera's median: blurred
FOCUS_RATIO = 0.2  # an episode's sharpness below this share of the dataset's: out of focus
CORRUPT_SHARE = 0.01  # of a camera's frames not decoding: flagged (a stray one only counted)
DEPTH_HOLES = 0.5  # share of a depth image without a return above which the frame is bad
DEPTH_STILL_M = 1e-4  # mean depth change (m) below which two depth samples are one image


def laplacian_variance(gray: npt.NDArray[np.uint8]) -> float:
    g = gray.astype(np.float32)
    if g.shape[0] < 3 or g.shape[1] < 3:
        return 0.0
    lap = g[:-2, 1:-1] + g[2:, 1:-1] + g[1:-1, :-2] + g[1:-1, 2:] - 4 * g[1:-1, 1:-1]
    return float(lap.var())


@dataclass(frozen=True)
class Run:
    seconds: float
    start_s: float
    end_s: float
    first: int = -1  # sample indices of the stretch
    last: int = -1


def longest_run(mask: npt.NDArray[np.bool_], t_s: npt.NDArray[np.float64], step_s: float) -> Run:
    """The longest stretch of consecutive True samples, as a duration: from its first sample
    to the next good one (the last one plus a sampling period at the end), so a single
    sample is a stretch of one period, and frames decoded around the edges make it exact."""
    best = Run(0.0, 0.0, 0.0)
    i, n = 0, mask.size
    while i < n:
        if not mask[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and mask[j + 1]:
            j += 1
        until = float(t_s[j + 1]) if j + 1 < n else float(t_s[j]) + step_s
        seconds = until - float(t_s[i])
        if seconds > best.seconds:
            best = Run(seconds, float(t_s[i]), float(t_s[j]), i, j)
        i = j + 1
    return best


@dataclass
class CameraHealth:
    metrics: dict[str, float | None]
    problems: dict[str, tuple[float, float, str]]  # reason -> (value, threshold, words)
    # Log-time spans between each flagged stretch's edge samples and their neighbours: the
    # frames to decode to place the edges exactly (service/mcapio/cameras.py `resample`).
    edges: list[tuple[int, int]] = field(default_factory=list)


def judge_camera(
    topic: str,
    frame_ns: npt.NDArray[np.int64],
    sample_ns: Sequence[int],
    gray: Sequence[npt.NDArray[Any]],
    errors: int,
    action_span_ns: tuple[int, int] | None,
    p: Policy,
    first_error: str = "",
    depth: bool = False,
    reference: float | None = None,
) -> CameraHealth:
    """One camera's metrics and what is wrong with it (pure: arrays in, numbers out)."""
    origin = int(action_span_ns[0]) if action_span_ns else int(frame_ns[0]) if frame_ns.size else 0
    t = m.timing(frame_ns, p.clock_jump_s)
    out: dict[str, float | None] = {
        "frames": float(frame_ns.size),
        "rate_hz": t.rate_hz,
        "rate_jitter": t.jitter,
        "max_gap_s": t.max_gap_s,
        "corrupt_frames": float(errors),
    }
    problems: dict[str, tuple[float, float, str]] = {}
    edges: list[tuple[int, int]] = []
    samples = np.asarray(sample_ns, dtype=np.int64)

    def at(s: float) -> str:
        return f"{s:.1f} s"

    if errors and errors > CORRUPT_SHARE * max(1, frame_ns.size + errors):
        problems["camera_corrupt"] = (
            float(errors),
            0.0,
            f"{errors} frames do not decode ({first_error})",
        )
    if frame_ns.size >= 2 and t.median_dt_s:
        limit = p.max_gap_s if p.max_gap_s is not None else p.gap_factor * t.median_dt_s
        if t.max_gap_s is not None and t.max_gap_s > limit:
            where = (t.max_gap_at_s or 0.0) + (frame_ns[0] - origin) / 1e9
            problems["camera_dropout"] = (
                t.max_gap_s,
                limit,
                f"no frame for {t.max_gap_s:.2f} s from {at(where)}",
            )
    if action_span_ns is not None and frame_ns.size:
        late = (int(frame_ns[0]) - action_span_ns[0]) / 1e9
        early = (action_span_ns[1] - int(frame_ns[-1])) / 1e9
        out["start_lag_s"], out["end_lead_s"] = late, early
        if late > p.camera_edge_seconds:
            problems["camera_late_start"] = (
                late,
                p.camera_edge_seconds,
                f"first frame {late:.1f} s after the first action",
            )
        if early > p.camera_edge_seconds:
            problems["camera_early_stop"] = (
                early,
                p.camera_edge_seconds,
                f"last frame {early:.1f} s before the last action",
            )
    if len(gray) >= 2 and depth:
        ts = (np.asarray(sample_ns, dtype=np.int64) - origin) / 1e9
        step = float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
        holes = np.array([float(np.isnan(g).mean()) if g.size else 1.0 for g in gray])
        still = np.concatenate([[False], [_same_depth(a, b) for a, b in itertools.pairwise(gray)]])
        still &= holes < 1.0  # no return at all is that, not a frozen sensor
        valid = [g[np.isfinite(g)] for g in gray]
        depths = np.concatenate(valid) if any(v.size for v in valid) else np.empty(0)
        out.update(
            hole_fraction=float(holes.mean()),
            median_depth_m=float(np.median(depths)) if depths.size else None,
        )
        for reason, mask, words in (
            ("camera_frozen", still, "the depth image does not change"),
            (
                "camera_depth_holes",
                holes > DEPTH_HOLES,
                f"over {DEPTH_HOLES:.0%} of the depth image has no return",
            ),
        ):
            _stretch(out, problems, edges, samples, reason, mask, words, ts, step, p)
    elif len(gray) >= 2:
        ts = (np.asarray(sample_ns, dtype=np.int64) - origin) / 1e9
        step = float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
        small = [g.astype(np.float32) for g in gray]
        means = np.array([g.mean() for g in small])
        stds = np.array([g.std() for g in small])
        same_shape = all(g.shape == small[0].shape for g in small)
        diffs = np.array(
            [np.abs(a - b).mean() if same_shape else 255.0 for a, b in itertools.pairwise(small)]
        )
        # Sample i is "still" when it equals the one before; a run of k still samples is k
        # periods of a frozen image.
        still = np.concatenate([[False], diffs < STILL])
        sharp = np.array([laplacian_variance(g) for g in gray])
        dark, bright = means < DARK, means > BRIGHT
        flat = (stds < FLAT) & ~dark & ~bright
        still &= ~(dark | bright | flat)  # a black or blank screen is that, not a frozen one
        median_sharp = float(np.median(sharp))
        blurred = (sharp < BLUR_RATIO * median_sharp) & ~dark & ~bright & ~flat
        if reference:
            out["sharpness_vs_dataset"] = median_sharp / reference
            if median_sharp < FOCUS_RATIO * reference:
                problems["camera_out_of_focus"] = (
                    median_sharp,
                    FOCUS_RATIO * reference,
                    f"the whole episode is blurred: sharpness {median_sharp:.0f}, under a "
                    f"fifth of the dataset's median for this camera ({reference:.0f})",
                )
        out.update(
            dark_fraction=float(dark.mean()),
            saturated_fraction=float(bright.mean()),
            low_contrast_fraction=float(flat.mean()),
            sharpness=median_sharp,
            mean_level=float(means.mean()),
        )
        for reason, mask, words in (
            ("camera_frozen", still, "the image does not change"),
            ("camera_dark", dark, "frames are black or nearly"),
            ("camera_saturated", bright, "frames are blown out"),
            ("camera_low_contrast", flat, "frames are flat (no contrast)"),
            (
                "camera_blurred",
                blurred,
                "frames are blurred (sharpness under a fifth of the camera's median)",
            ),
        ):
            _stretch(out, problems, edges, samples, reason, mask, words, ts, step, p)
    return CameraHealth({k: v for k, v in out.items()}, problems, edges)


def _same_depth(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> bool:
    """Two depth samples are one image: the same holes and the same depths (real sensors
    differ by millimetres of noise from frame to frame; a stuck driver repeats its buffer)."""
    if a.shape != b.shape:
        return False
    ha, hb = np.isnan(a), np.isnan(b)
    if not np.array_equal(ha, hb):
        return False
    both = ~ha
    return not both.any() or float(np.abs(a[both] - b[both]).mean()) < DEPTH_STILL_M


def _stretch(
    out: dict[str, float | None],
    problems: dict[str, tuple[float, float, str]],
    edges: list[tuple[int, int]],
    samples: npt.NDArray[np.int64],
    reason: str,
    mask: npt.NDArray[np.bool_],
    words: str,
    ts: npt.NDArray[np.float64],
    step: float,
    p: Policy,
) -> None:
    """The longest stretch of `mask` as a metric, and a problem when it lasts long enough."""
    run = longest_run(mask, ts, step)
    out[reason.removeprefix("camera_") + "_s"] = run.seconds
    limit = p.camera_frozen_seconds if reason == "camera_frozen" else p.camera_bad_seconds
    if run.seconds >= limit and mask.any():
        problems[reason] = (
            run.seconds,
            limit,
            f"{words} for {run.seconds:.1f} s, {run.start_s:.1f} s to {run.end_s:.1f} s",
        )
        period = int(step * 1e9)
        i, j = run.first, run.last
        if i > 0 and samples[i] - samples[i - 1] > 1:
            edges.append((int(samples[i - 1]) + 1, int(samples[i]) - 1))
        if j + 1 < samples.size and samples[j + 1] - samples[j] > 1:
            edges.append((int(samples[j]) + 1, int(samples[j + 1]) - 1))
        elif j + 1 == samples.size:
            edges.append((int(samples[j]) + 1, int(samples[j]) + period))


def _health(decoded: DecodedEpisode, ctx: Context) -> dict[str, CameraHealth]:
    action = decoded.streams.get("action")
    span = (
        (int(action.log_time_ns[0]), int(action.log_time_ns[-1]))
        if action is not None and len(action)
        else None
    )
    return {
        topic: judge_camera(
            topic,
            cam.times_ns,
            cam.sample_ns,
            cam.gray,
            cam.errors,
            span,
            ctx.policy,
            cam.first_error,
            cam.depth,
            ctx.camera_sharpness.get(topic),
        )
        for topic, cam in sorted(decoded.cameras.items())
    }


def edge_windows(decoded: DecodedEpisode, ctx: Context) -> dict[str, list[tuple[int, int]]]:
    """Per camera, the spans of log time around each flagged stretch's edges where every
    frame should be decoded (nothing when no stretch is flagged)."""
    return {t: h.edges for t, h in _health(decoded, ctx).items() if h.edges}


def _score(decoded: DecodedEpisode, ctx: Context) -> ScoreResult:
    result = ScoreResult()
    by_reason: dict[str, list[tuple[str, float, float, str]]] = {}
    for topic, health in _health(decoded, ctx).items():
        cam = decoded.cameras[topic]
        for name, value in health.metrics.items():
            result.metrics[f"camera:{topic}:{name}"] = value
        if cam.before_keyframe:  # a video recording that began mid-stream
            result.metrics[f"camera:{topic}:frames_before_keyframe"] = float(cam.before_keyframe)
        for reason, (value, threshold, words) in health.problems.items():
            by_reason.setdefault(reason, []).append((topic, value, threshold, words))
    for reason, hits in sorted(by_reason.items()):
        worst = max(hits, key=lambda h: h[1])
        detail = "; ".join(f"{topic}: {words}" for topic, _, _, words in hits)
        result.flags.append(Flag(reason, worst[1], worst[2], detail))
    return result


CAMERA = Scorer("camera", VERSION, _score)

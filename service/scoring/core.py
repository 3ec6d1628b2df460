"""The built-in `core` scorer: every per-episode metric and scoring-time flag.

Metric names are flat strings; the action stream defines the episode's steps (the observation
stream when no actions are logged). Relative flags (`length_outlier`, `jerk_outlier`) are not
set here: they depend on the dataset as it is now and are evaluated at query time
(service/scoring/relative.py).

Quality score in [0, 1], for ranking: `finite × length_ok × mean(smooth, motion, instruction,
success)` where smooth = 1 / (1 + jerk / mean action σ) (scale free), motion = 1 − the larger
of the frozen and idle fractions, instruction is 1 unless the task text is empty or a
placeholder, success is 1 / 0 / 0.5 for true / false / unknown.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import numpy.typing as npt

from service.mcapio.decode import DecodedEpisode, Stream
from service.scoring import between, jumps
from service.scoring import metrics as m
from service.scoring.moments import NAME as MOMENTS
from service.scoring.moments import DimMoments
from service.scoring.policy import Policy
from service.scoring.registry import Context, Flag, Scorer, ScoreResult
from service.scoring.relative import CAMERA_METRIC

VERSION = "8"
SAMPLE_ROWS = 32
MAX_POSITIONS = 100


def _stream_metrics(
    prefix: str, s: Stream, out: dict[str, float | None], jump_s: float
) -> m.Timing:
    t = m.timing(s.log_time_ns, jump_s)
    bad = m.nonfinite(s.values)
    frozen_s, frozen_frac = m.longest_frozen_s(s.values, s.log_time_ns)
    out.update(
        {
            f"{prefix}length": float(t.length),
            f"{prefix}duration_s": t.duration_s,
            f"{prefix}rate_hz": t.rate_hz,
            f"{prefix}rate_jitter": t.jitter,
            f"{prefix}max_gap_s": t.max_gap_s,
            f"{prefix}max_gap_at_s": t.max_gap_at_s,
            f"{prefix}duplicate_stamps": float(t.duplicate_stamps),
            f"{prefix}nonfinite_values": float(bad.count),
            f"{prefix}nonfinite_rows": float(bad.rows),
            f"{prefix}nonfinite_first_row": None if bad.first_row is None else float(bad.first_row),
            f"{prefix}frozen_s": frozen_s,
            f"{prefix}frozen_fraction": frozen_frac,
            f"{prefix}dims": float(s.values.shape[1]) if s.values.ndim == 2 else 0.0,
            f"{prefix}median_dt_s": t.median_dt_s,
            f"{prefix}stray_stamps": float(t.stray_stamps),
            f"{prefix}out_of_order_stamps": float(s.out_of_order),
        }
    )
    return t


def _jump_flag(
    role: str,
    prefix: str,
    s: Stream,
    switches: npt.NDArray[np.bool_],
    p: Policy,
    flags: list[Flag],
    out: dict[str, float | None],
) -> None:
    share, detail = jumps.judge(role, s.values, s.log_time_ns, s.names, switches, p.jump_fraction)
    out[f"{prefix}jump_share"] = share
    if detail is None:
        return
    # One flag a reason: where both streams jump, one says both (and why, once).
    for i, f in enumerate(flags):
        if f.reason == "discontinuity":
            both = f"{f.detail.removesuffix(f' — {jumps.WHY}')}; {detail} — {jumps.WHY}"
            flags[i] = Flag("discontinuity", max(f.value or 0.0, share), p.jump_fraction, both)
            return
    flags.append(Flag("discontinuity", share, p.jump_fraction, f"{detail} — {jumps.WHY}"))


def _time_flags(
    role: str, s: Stream, t: m.Timing, p: Policy, flags: list[Flag], clock: str = "log_time"
) -> None:
    """Pauses and clock jumps, judged on the stream's own clock (`clock`: its name)."""
    if t.max_gap_s is not None and t.median_dt_s:
        limit = p.max_gap_s if p.max_gap_s is not None else p.gap_factor * t.median_dt_s
        if t.max_gap_s > limit:
            basis = "" if p.max_gap_s is not None else f" ({p.gap_factor:g}× the median interval)"
            flags.append(
                Flag(
                    "timing_gap",
                    t.max_gap_s,
                    limit,
                    f"{role} {s.topic}: no message for {t.max_gap_s:.3g} s at "
                    f"{t.max_gap_at_s:.3g} s{basis}",
                )
            )
    # Intervals of 0: the main run's, as the rate is measured there.
    intervals = t.length - t.stray_stamps - 1
    if intervals > 0 and t.duplicate_stamps > p.max_duplicate_stamp_fraction * intervals:
        on_log_time = clock == "log_time"
        name = "log time" if on_log_time else clock
        if t.duplicate_stamps == intervals:
            what = f"all {intervals + 1} messages carry one {name}: " + (
                "a writer that never set log_time?"
                if on_log_time
                else f"a publisher that never fills {clock}? Time the steps by log_time "
                f"(the dataset's {role}_clock)."
            )
        else:
            what = (
                f"{t.duplicate_stamps} of {intervals + 1} messages carry the {name} of the "
                "one before: " + ("logged twice?" if on_log_time else "stamped twice?")
            )
        flags.append(
            Flag(
                "duplicate_stamps",
                t.duplicate_stamps / intervals,
                p.max_duplicate_stamp_fraction,
                f"{role} {s.topic}: {what} Its rate, pauses and jerk per second cannot be trusted",
            )
        )
    if t.stray_stamps:
        flags.append(
            Flag(
                "clock_jump",
                t.clock_jump_s,
                p.clock_jump_s,
                f"{role} {s.topic}: {t.stray_stamps} message(s) stamped {t.clock_jump_s:.3g} s "
                "away from the rest; duration and rate are measured without them",
            )
        )


def _range_flag(role: str, s: Stream, p: Policy, flags: list[Flag]) -> None:
    bounded = role == "action" and p.action_low is not None and p.action_high is not None
    low = np.array(p.action_low) if bounded else None
    high = np.array(p.action_high) if bounded else None
    found = m.out_of_range(s.values, p.max_abs_value, low, high, p.bounds_margin)
    if found is None:
        return
    name = s.names[found.dim] if found.dim < len(s.names) else f"[{found.dim}]"
    flags.append(
        Flag(
            "out_of_range",
            found.worst,
            found.limit,
            f"{role} {name}: {found.count} value(s) beyond {found.limit:.3g} "
            f"(worst {found.worst:.3g})",
        )
    )


def failure_draw(episode_id: str) -> float:
    """A stable uniform draw in [0, 1) per episode: the first 48 bits of sha256(id)."""
    return int(hashlib.sha256(episode_id.encode()).hexdigest()[:12], 16) / float(1 << 48)


def kept_failure(episode_id: str, fraction: float) -> bool:
    """A seeded, stable share of failures kept for recovery learning."""
    return failure_draw(episode_id) < fraction


def score(episode: DecodedEpisode, ctx: Context) -> ScoreResult:
    # Absurd values overflow intermediate results to inf; those metrics are stored as null
    # and the values themselves are flagged out_of_range, so the warnings say nothing new.
    with np.errstate(all="ignore"):
        return _score(episode, ctx)


def _by_column(s: Stream | None) -> Stream | None:
    """The stream with its values stored column by column. Nearly every metric reduces over
    steps per dimension; on a (1500, 7) array stored row by row numpy's inner loop runs over
    7 values, and those reductions cost 5-10x more (one copy here pays for itself)."""
    if s is None or s.values.ndim != 2 or s.values.flags.f_contiguous:
        return s
    return dataclasses.replace(s, values=np.asfortranarray(s.values))


def _score(episode: DecodedEpisode, ctx: Context) -> ScoreResult:
    p = ctx.policy
    out: dict[str, float | None] = {}
    flags: list[Flag] = []
    vectors: dict[str, list[float]] = {}
    action = _by_column(episode.streams.get("action"))
    obs = _by_column(episode.streams.get("observation"))
    main = action if action is not None and len(action) else obs
    never: list[str] = []  # dimensions with no finite value at all, in words
    timings: dict[str, m.Timing] = {}
    for role, s in (("action", action), ("observation", obs)):
        if s is not None and len(s):
            tm = timings[role] = _stream_metrics(
                "" if role == "action" else "obs_", s, out, p.clock_jump_s
            )
            clock = str((episode.decoding.get(role) or {}).get("clock") or "log_time")
            _time_flags(role, s, tm, p, flags, clock)
            _range_flag(role, s, p, flags)
            finite = np.isfinite(s.values)
            rows = np.flatnonzero(~finite.all(axis=1))
            if rows.size:  # where the NaN/Inf are, for "show me" (first 100 steps)
                vectors[f"{role}_nonfinite_steps"] = rows[:MAX_POSITIONS].astype(float).tolist()
                never += _never_finite(role, s, finite)
    if action is not None and obs is not None and {"action", "observation"} <= timings.keys():
        between.edge_flags(episode, action, obs, timings, p, flags, out)
    # No actions means nothing to imitate: flagged. Missing observations only cost the
    # fingerprint and tracking metrics, and many datasets log no state topic at all.
    out["has_observation"] = 0.0 if "observation" in episode.missing else 1.0
    # What the relative camera_missing rule compares (service/scoring/relative.py): stored
    # for every episode, with no camera too, so "none" differs from "scored before cameras".
    out[CAMERA_METRIC] = float(len(episode.cameras))
    has = ", ".join(episode.topics) or "none"
    if "action" in episode.missing:
        topic = action.topic if action is not None else "the action topic"
        flags.append(
            Flag("missing_stream", 0.0, None, f"no messages on {topic}; the file's topics: {has}")
        )
    elif "observation" in episode.missing and ctx.observation_required:
        topic = obs.topic if obs is not None else "the observation topic"
        flags.append(
            Flag(
                "missing_stream",
                0.0,
                None,
                f"no messages on the mapped observation topic {topic}; the file's topics: {has}",
            )
        )
    for role, topics in sorted(episode.missing_joined.items()):
        flags.append(
            Flag(
                "missing_stream",
                0.0,
                None,
                f"no messages on {', '.join(topics)}, joined to the {role}s; the file's "
                f"topics: {has}",
            )
        )
    for role, why in sorted(episode.mismatched.items()):
        flags.append(Flag("dimension_mismatch", None, None, f"{role}s: {why}"))
    length = len(main) if main is not None else 0
    out["length"] = float(length)
    out.setdefault("duration_s", 0.0)
    if episode.read_path == "truncated":
        flags.append(
            Flag(
                "truncated_file",
                None,
                None,
                "the file ends inside a record (a recorder that crashed or lost power): "
                f"scored from its whole records, {length} steps over "
                f"{out['duration_s'] or 0.0:.3g} s; whatever was recorded after the cut is lost",
            )
        )

    nonfinite = (out.get("nonfinite_values") or 0.0) + (out.get("obs_nonfinite_values") or 0.0)
    if nonfinite:
        flags.append(Flag("nan_or_inf", nonfinite, 0.0, "; ".join([_nonfinite_text(out), *never])))
    if length < p.min_length:
        flags.append(
            Flag(
                "too_short",
                float(length),
                float(p.min_length),
                f"{length} steps; the dataset's policy wants at least {p.min_length}",
            )
        )
    if p.max_length is not None and length > p.max_length:
        flags.append(
            Flag(
                "too_long",
                float(length),
                float(p.max_length),
                f"{length} steps; the dataset's policy allows at most {p.max_length}",
            )
        )
    out["success"] = None if ctx.success is None else float(ctx.success)
    if (
        p.success_only
        and ctx.success is False
        and not kept_failure(ctx.episode_id, p.keep_failed_fraction)
    ):
        flags.append(
            Flag("failed_episode", 0.0, None, "the episode failed and the policy keeps successes")
        )
    problem = m.instruction_problem(ctx.task)
    out["instruction_ok"] = 0.0 if problem else 1.0
    if problem:
        flags.append(Flag("bad_instruction", None, None, f"task text is {problem}"))

    smooth = 1.0
    if action is not None and len(action):
        a, t = action.values, action.log_time_ns
        jerk = m.jerk_per_step(a)
        out["jerk"] = jerk
        # Over the continuous dimensions: a gripper's open/close is a switch, and the spike
        # of its third difference at each switch is not a shaky motion (docs/scoring.md).
        switches = m.discrete_dims(a)
        out["discrete_dims"] = float(np.count_nonzero(switches))
        out["jerk_per_s3"] = m.jerk_per_second(m.continuous(a, switches), t)
        _jump_flag("actions", "", action, switches, p, flags, out)
        if p.jerk_threshold is not None and jerk > p.jerk_threshold:
            flags.append(
                Flag(
                    "high_jerk",
                    jerk,
                    p.jerk_threshold,
                    f"mean jerk {jerk:.3g} per step is above the policy's {p.jerk_threshold:g}",
                )
            )
        stats = DimMoments.of(a)
        if (
            p.action_low is not None
            and p.action_high is not None
            and len(p.action_low) == a.shape[1]
        ):
            util = m.utilisation_bounds(
                stats.min, stats.max, np.array(p.action_low), np.array(p.action_high)
            )
            out["utilisation_from_bounds"] = 1.0
        else:
            util = m.utilisation_course(stats.min, stats.max)
            out["utilisation_from_bounds"] = 0.0
        finite_util = util[np.isfinite(util)]
        out["range_utilisation"] = float(finite_util.mean()) if finite_util.size else None
        # Combinable into dataset statistics (service/scoring/moments.py).
        vectors[MOMENTS] = stats.encode()
        vectors["action_utilisation"] = util.tolist()
        vectors["action_sample"] = m.sample_rows(a, SAMPLE_ROWS).ravel().tolist()
        sd = stats.std[np.isfinite(stats.std)]
        scale = float(sd.mean()) if sd.size else 0.0
        smooth = (
            1.0 / (1.0 + jerk / (scale + 1e-8)) if np.isfinite(jerk) and np.isfinite(scale) else 0.0
        )
        if p.action_kind == "absolute" and obs is not None and len(obs):
            out["tracking_offset"] = m.tracking_offset(a, t, obs.values, obs.log_time_ns)
        if obs is not None and len(obs) and "observation" not in episode.missing:
            between.stuck_flag(episode, action, obs, switches, p, flags, out)
    if obs is not None and len(obs):
        _jump_flag("observations", "obs_", obs, m.discrete_dims(obs.values), p, flags, out)
        fp = m.fingerprint(obs.values)
        if fp is not None:
            vectors["fingerprint"] = fp.tolist()
    kept: tuple[int, int] | None = None  # the main stream's steps a trainer keeps, on log time
    if main is not None and len(main):
        idle = m.idle_head_tail(main.values)
        out.update(
            idle_head_steps=float(idle.head_steps),
            idle_tail_steps=float(idle.tail_steps),
            keep_start=float(idle.keep_start),
            keep_end=float(idle.keep_end),
        )
        if idle.keep_end > idle.keep_start:
            shift = between.on_log_time(episode, "action" if main is action else "observation")
            t_main = main.log_time_ns
            kept = (int(t_main[idle.keep_start]) + shift, int(t_main[idle.keep_end - 1]) + shift)
    # A robot at rest before and after the demonstration is trimmed by the keep range, not a
    # frozen stream: with quantised encoders (or a leader arm's) it reads exactly the same.
    streams = {"action": action, "observation": obs}
    within = {role: between.frozen_within(episode, role, s, kept) for role, s in streams.items()}
    frozen = max(within.values())
    out["frozen_kept_s"] = frozen
    frozen_frac = max(out.get("frozen_fraction") or 0.0, out.get("obs_frozen_fraction") or 0.0)
    if frozen > p.frozen_seconds or (length >= 2 and frozen_frac >= 1.0):
        text = between.frozen_text(streams, within, p.frozen_seconds)
        flags.append(Flag("frozen_stream", frozen, p.frozen_seconds, text))

    idle_frac = ((out.get("idle_head_steps") or 0.0) + (out.get("idle_tail_steps") or 0.0)) / max(
        1, length
    )
    components = {
        "quality_finite": 0.0
        if nonfinite or any(f.reason == "out_of_range" for f in flags)
        else 1.0,
        "quality_length": 0.0 if any(f.reason in ("too_short", "too_long") for f in flags) else 1.0,
        "quality_smooth": smooth,
        "quality_motion": max(0.0, 1.0 - max(frozen_frac, min(1.0, idle_frac))),
        "quality_instruction": out["instruction_ok"] or 0.0,
        "quality_success": 0.5 if ctx.success is None else float(ctx.success),
    }
    out.update(components)
    soft = np.mean(
        [
            components[k]
            for k in ("quality_smooth", "quality_motion", "quality_instruction", "quality_success")
        ]
    )
    out["quality"] = components["quality_finite"] * components["quality_length"] * float(soft)
    return ScoreResult(metrics=out, flags=flags, vectors=vectors)


def _never_finite(role: str, s: Stream, finite: npt.NDArray[np.bool_]) -> list[str]:
    """A dimension that is NaN/Inf at every step is a joint or field with no reading at all
    (a passive joint a driver publishes as NaN), not a glitch: name it and the setting that
    leaves it out."""
    dead = np.flatnonzero(~finite.any(axis=0))
    if not dead.size:
        return []
    names = [s.names[i] if i < len(s.names) else f"[{i}]" for i in dead.tolist()]
    shown = ", ".join(n[:40] for n in names[:6]) + (", …" if len(names) > 6 else "")
    return [
        f"{role} dimension{'s' * (len(names) != 1)} {shown} never hold a finite value (a joint "
        f"with no reading?): the dataset's {role}_drop leaves them out"
    ]


def _nonfinite_text(out: dict[str, float | None]) -> str:
    """Where the NaN/Inf values are, in words: per stream, how many, in how many steps, and
    the first step."""
    parts = []
    for role, prefix in (("action", ""), ("observation", "obs_")):
        count = int(out.get(f"{prefix}nonfinite_values") or 0)
        if count:
            rows = int(out.get(f"{prefix}nonfinite_rows") or 0)
            first = out.get(f"{prefix}nonfinite_first_row")
            at = f", the first at step {int(first)}" if first is not None else ""
            parts.append(
                f"{count} NaN/Inf value{'s' if count != 1 else ''} in {rows} "
                f"step{'s' if rows != 1 else ''} of the {role} stream{at}"
            )
    return "; ".join(parts) or "non-finite values in the streams"


CORE = Scorer(name="core", version=VERSION, score=score)

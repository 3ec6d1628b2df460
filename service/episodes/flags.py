"""An episode's flags as a reader sees them: stored ones plus relative ones judged now."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.datasets.statistics import Judge, Judged, judgements
from service.db.models import Episode, EpisodeFlag, EpisodeMetric
from service.episodes.schemas import FlagOut
from service.scoring.relative import CAMERA_METRIC, JERK_METRIC

# Each built-in reason in plain words, for curators (the UI and `GET /flags/reasons`).
REASON_TEXT: dict[str, str] = {
    "nan_or_inf": "An action or observation holds NaN or infinite values: a sensor or the "
    "logger broke, and training on it poisons the gradients.",
    "too_short": "Fewer steps than the dataset's minimum length: usually an aborted or "
    "truncated recording.",
    "too_long": "More steps than the dataset's maximum length: the operator may have "
    "forgotten to stop recording.",
    "failed_episode": "The episode is marked as a failure and the dataset keeps successes only.",
    "high_jerk": "The actions' jerk (third difference) exceeds the dataset's absolute "
    "threshold: shaky teleoperation or a controller glitch.",
    "discontinuity": "In one step a dimension moved a large share of its range, many times its "
    "usual largest step: the stream teleports (a teleop device that reconnected, an IK "
    "solution that flipped, an encoder that read garbage, a state reset).",
    "frozen_stream": "A stream did not change for longer than the policy allows: a stuck "
    "sensor or a paused robot.",
    "bad_instruction": "The task instruction is empty, a placeholder or unreadable.",
    "missing_stream": "A mapped topic (action or observation) holds no message.",
    "out_of_range": "A value is absurdly large though finite (beyond the policy's max_abs_value "
    "or well outside the declared action bounds): an uninitialised buffer, a unit bug or a "
    "runaway integrator. Left out of the dataset's statistics.",
    "timing_gap": "A stream paused much longer than its usual interval (gap_factor × the "
    "median, or max_gap_s): a dropout or a stalled logger. A stream the network delivered in "
    "bursts looks the same on log time: the dataset's action_clock (or observation_clock) "
    "can time it by the messages' own stamps (header.stamp).",
    "clock_jump": "Some messages carry stamps far from the rest (a stale or reset clock); "
    "duration and rate are measured without them.",
    "duplicate_stamps": "Many of a stream's messages carry the same time as the one before "
    "on its clock (more than the policy's max_duplicate_stamp_fraction, 5 %): on log time, "
    "messages logged twice (two subscriptions, a replayed buffer) or a writer that never set "
    "log_time; on header.stamp, a publisher that never fills its stamps. The episode's rate, "
    "pauses and jerk per second cannot be trusted.",
    "truncated_file": "The file ends inside a record, before its Footer: the recorder "
    "crashed, was killed or lost power. It was accepted on request (accept_truncated) and "
    "scored from its whole records; what was recorded after the cut is lost.",
    "dimension_mismatch": "The episode's action or observation dimensions are not the "
    "dataset's (another robot, a renamed joint, another width): its columns cannot be combined "
    "with the other episodes' in statistics or batches. The dataset's order is pinned from its "
    "first scored episode or set in its config (action_names, observation_names); an episode "
    "that lists the same names in another order is read in the dataset's order instead.",
    "length_outlier": "The length is far from the dataset's other episodes (3σ, or the "
    "robust MAD rule), judged against the dataset as it is now. Length is how long the "
    "episode's clock ran, so episodes recorded at another control rate are judged alike; "
    "steps where some episode has no clock that ran.",
    "jerk_outlier": "The time-normalised jerk is above the dataset's mean + 2σ and at least "
    "the policy's jerk_outlier_ratio (1.25) times that mean, judged against the dataset as it "
    "is now: much less smooth than its peers.",
    "worst_fraction": "A curator flagged the dataset's lowest-quality fraction in one step.",
    "observation_late_start": "The observations start well after the first action (the "
    "policy's observation_edge_seconds, or two of their intervals): a topic the recorder "
    "discovered late or a driver started late. The first actions have no observation to pair "
    "with.",
    "observation_early_stop": "The observations stop well before the last action: a driver "
    "that crashed, a link that dropped. The last actions have no observation newer than "
    "the one before the stop, which no gap inside either stream shows.",
    "stuck_joint": "One joint's reading held exactly one value for longer than the policy's "
    "frozen_seconds while its command swept on and the rest of the robot moved: a stuck "
    "encoder, a servo that lost torque or a joint jammed against something. Grippers are left "
    "out (one closed on an object holds still while its command squeezes on).",
    "camera_frozen": "A camera's image stopped changing while the episode went on (a frozen "
    "driver or a stalled pipeline): the policy's camera_frozen_seconds or longer.",
    "camera_dark": "A camera's frames are black or nearly so for a stretch: a covered lens, "
    "lights off, or a camera that lost its exposure.",
    "camera_saturated": "A camera's frames are blown out (nearly all white) for a stretch.",
    "camera_low_contrast": "A camera's frames are flat (almost no contrast) for a stretch: "
    "fog, a lens cap, a uniform wall.",
    "camera_blurred": "A camera's frames are far less sharp than its own usual (the variance "
    "of the Laplacian under a fifth of its median) for a stretch: motion blur, a smeared lens.",
    "camera_dropout": "A camera delivered no frame for much longer than its usual interval "
    "(gap_factor × the median, or max_gap_s).",
    "camera_late_start": "A camera's first frame comes long after the first action "
    "(camera_edge_seconds): the start of the episode has no images.",
    "camera_early_stop": "A camera's last frame comes long before the last action: the end of "
    "the episode has no images.",
    "near_duplicate": "The episode's trajectory (and first camera) nearly equals an earlier "
    "episode's: the same demonstration recorded twice, re-exported or replayed. The detail "
    "names the twin.",
    "camera_corrupt": "Some of a camera's frames do not decode (cut short or damaged); the "
    "camera's other frames are still judged.",
    "camera_missing": "The episode has fewer cameras than most of its dataset's other "
    "episodes (80 % of them have more), judged against the dataset as it is now: a camera "
    "unplugged, not launched or not recorded.",
    "camera_out_of_focus": "A camera's whole episode is far less sharp than the same camera "
    "in the dataset's other episodes (under a fifth of their median): a smeared, fogged or "
    "misfocused lens, judged against the dataset when the episode was scored.",
    "camera_depth_holes": "Most of a depth camera's image has no return for a stretch: a "
    "covered or dirty sensor, a target out of range, an emitter that went off.",
}
BUILTIN_REASONS = frozenset(REASON_TEXT)


def relative_flags(j: Judged, episode_id: str, metrics: dict[str, float | None]) -> list[FlagOut]:
    i = j.at(episode_id)
    if i is None:
        return []
    g = j.judgement
    out: list[FlagOut] = []
    if g.length_out[i]:
        steps = metrics.get("length")
        # The value and threshold are in what was judged: seconds where the dataset's
        # episodes all have a clock that ran, steps otherwise (Judgement.length_unit).
        length = metrics.get("duration_s") if g.length_unit == "s" else steps
        above = length is not None and length > g.length_hi[i]
        what = (
            f"lasts {length:.3g} s ({steps:.0f} steps)"
            if g.length_unit == "s" and length is not None and steps is not None
            else f"length ({g.length_basis()})"
        )
        out.append(
            FlagOut(
                reason="length_outlier",
                value=length,
                threshold=_num(g.length_hi[i] if above else g.length_lo[i]),
                detail=f"{what}, beyond {g.length_text(i)}",
                scorer_version="relative",
                relative=True,
            )
        )
    if g.camera_out.size and g.camera_out[i]:
        out.append(
            FlagOut(
                reason="camera_missing",
                value=metrics.get(CAMERA_METRIC),
                threshold=None,
                detail=g.camera_text(i),
                scorer_version="relative",
                relative=True,
            )
        )
    if g.jerk_out[i]:
        out.append(
            FlagOut(
                reason="jerk_outlier",
                value=metrics.get(JERK_METRIC),
                threshold=_num(g.jerk_hi[i]),
                detail=g.jerk_text(i),
                scorer_version="relative",
                relative=True,
            )
        )
    return out


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def flags_for_page(
    session: Session,
    episodes: Sequence[Episode],
    stored: dict[str, list[EpisodeFlag]],
    metrics: dict[str, list[EpisodeMetric]],
    judge: Judge = judgements,
) -> dict[str, list[FlagOut]]:
    judged = judge(session, sorted({e.dataset for e in episodes})) if episodes else {}
    out: dict[str, list[FlagOut]] = {}
    for e in episodes:
        flags = [
            FlagOut(
                reason=f.reason,
                value=f.value,
                threshold=f.threshold,
                detail=f.detail,
                scorer_version=f"{f.scorer} {f.scorer_version}",
            )
            for f in stored.get(e.id, [])
        ]
        if e.status == "scored":
            values = {m.name: m.value for m in metrics.get(e.id, [])}
            for f in relative_flags(judged[e.dataset], e.id, values):
                if f.reason == "camera_missing":
                    missing = missing_cameras(session, e, values)
                    if missing:
                        f.detail += f"; the others record {', '.join(missing)}"
                flags.append(f)
        out[e.id] = flags
    return out


SAMPLE_PEERS = 20


def missing_cameras(session: Session, episode: Episode, metrics: dict[str, Any]) -> list[str]:
    """The camera topics recent episodes of the dataset with more cameras recorded and this
    one did not (from `camera:<topic>:frames`): a bounded sample, two index lookups."""
    mine = {n.split(":", 1)[1].rsplit(":", 1)[0] for n in metrics if _is_frames(n)}
    peers = session.scalars(
        select(Episode.id)
        .where(Episode.dataset == episode.dataset, Episode.cameras > (episode.cameras or 0))
        .order_by(Episode.id.desc())
        .limit(SAMPLE_PEERS)
    ).all()
    if not peers:
        return []
    names = session.scalars(
        select(EpisodeMetric.name).where(
            EpisodeMetric.episode_id.in_(peers), EpisodeMetric.name.like("camera:%:frames")
        )
    ).all()
    theirs = {n.split(":", 1)[1].rsplit(":", 1)[0] for n in names if _is_frames(n)}
    return sorted(theirs - mine)


def _is_frames(name: str) -> bool:
    return name.startswith("camera:") and name.endswith(":frames")

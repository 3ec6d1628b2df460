"""An episode's flags as a reader sees them: stored ones plus relative ones judged now."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy.orm import Session

from service.datasets.statistics import baselines
from service.db.models import Episode, EpisodeFlag, EpisodeMetric
from service.episodes.schemas import FlagOut
from service.scoring.relative import SIGMA_JERK, Baseline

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
    "frozen_stream": "A stream did not change for longer than the policy allows: a stuck "
    "sensor or a paused robot.",
    "bad_instruction": "The task instruction is empty, a placeholder or unreadable.",
    "missing_stream": "A mapped topic (action or observation) holds no message.",
    "length_outlier": "The length is far from the dataset's other episodes (3σ, or the "
    "robust MAD rule), judged against the dataset as it is now.",
    "jerk_outlier": "The jerk is above the dataset's mean + 2σ, judged against the dataset "
    "as it is now: much less smooth than its peers.",
    "worst_fraction": "A curator flagged the dataset's lowest-quality fraction in one step.",
}
BUILTIN_REASONS = frozenset(REASON_TEXT)


def relative_flags(base: Baseline, metrics: dict[str, float | None]) -> list[FlagOut]:
    out: list[FlagOut] = []
    length, jerk = metrics.get("length"), metrics.get("jerk")
    if base.length_outlier(length):
        rule = "3σ from the mean" if base.rule == "sigma" else "robust z > 3.5 (median/MAD)"
        out.append(
            FlagOut(
                reason="length_outlier",
                value=length,
                threshold=base.length_hi
                if length and base.length_hi and length > base.length_hi
                else base.length_lo,
                detail=f"length beyond {rule} of {base.length.count} episodes "
                f"(mean {base.length.mean:.1f}, σ {base.length.std:.1f})",
                scorer_version="relative",
                relative=True,
            )
        )
    if base.jerk_outlier(jerk):
        out.append(
            FlagOut(
                reason="jerk_outlier",
                value=jerk,
                threshold=base.jerk_hi,
                detail=f"jerk above mean + {SIGMA_JERK:g}σ of {base.jerk.count} episodes",
                scorer_version="relative",
                relative=True,
            )
        )
    return out


def flags_for_page(
    session: Session,
    episodes: Sequence[Episode],
    stored: dict[str, list[EpisodeFlag]],
    metrics: dict[str, list[EpisodeMetric]],
) -> dict[str, list[FlagOut]]:
    bases = baselines(session, sorted({e.dataset for e in episodes})) if episodes else {}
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
            flags += relative_flags(bases[e.dataset], values)
        out[e.id] = flags
    return out

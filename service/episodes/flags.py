"""An episode's flags as a reader sees them: stored ones plus relative ones judged now."""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy.orm import Session

from service.datasets.statistics import baselines
from service.db.models import Episode, EpisodeFlag, EpisodeMetric
from service.episodes.schemas import FlagOut
from service.scoring.relative import SIGMA_JERK, Baseline

BUILTIN_REASONS = frozenset(
    {
        "nan_or_inf",
        "too_short",
        "too_long",
        "failed_episode",
        "high_jerk",
        "frozen_stream",
        "bad_instruction",
        "missing_stream",
        "length_outlier",
        "jerk_outlier",
        "worst_fraction",
    }
)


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

"""What the camera scorer judges a whole episode against: per camera topic, the median
sharpness of the dataset's scored episodes (their `camera:<topic>:sharpness` metrics).

A median over a dataset is one index range (`ix_episode_metrics_dataset_name` covers dataset,
name and value): a count, then one row at its middle. A worker keeps each answer for
`REFRESH_S`, so a dataset of 10^6 episodes costs that pair of queries once a minute per camera,
not once per episode. The reference is the dataset as it was when the episode was scored; a
rescore judges again against the dataset as it is then.
"""

from __future__ import annotations

import time
from collections.abc import Iterable

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db.models import EpisodeMetric
from service.scoring.relative import MIN_BASELINE

REFRESH_S = 60.0


def median_metric(session: Session, dataset: str, name: str) -> tuple[float | None, int]:
    """(the median of a metric over a dataset's episodes, how many have it); None under
    MIN_BASELINE episodes."""
    where = (
        EpisodeMetric.dataset == dataset,
        EpisodeMetric.name == name,
        EpisodeMetric.value.is_not(None),
    )
    n = int(session.scalar(select(func.count()).select_from(EpisodeMetric).where(*where)) or 0)
    if n < MIN_BASELINE:
        return None, n
    middle = session.scalar(
        select(EpisodeMetric.value).where(*where).order_by(EpisodeMetric.value).offset(n // 2)
    )
    return (float(middle) if middle is not None else None), n


class SharpnessReference:
    """A worker's cache of per-camera sharpness medians, refreshed every REFRESH_S."""

    def __init__(self, refresh_s: float = REFRESH_S) -> None:
        self.refresh_s = refresh_s
        self._cache: dict[tuple[str, str], tuple[float | None, float]] = {}

    def get(self, session: Session, dataset: str, topics: Iterable[str]) -> dict[str, float]:
        now = time.monotonic()
        out: dict[str, float] = {}
        for topic in topics:
            hit = self._cache.get((dataset, topic))
            if hit is None or now - hit[1] > self.refresh_s:
                value, _ = median_metric(session, dataset, f"camera:{topic}:sharpness")
                hit = self._cache[(dataset, topic)] = (value, now)
            if hit[0] is not None and hit[0] > 0:
                out[topic] = hit[0]
        return out

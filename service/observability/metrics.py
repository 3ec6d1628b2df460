"""Prometheus metrics, one registry per app (no global state, so tests can build many apps).

Upload counters live in the API process. Job and scoring figures are read from the database at
scrape time: workers are other processes, possibly on other machines, and the database is the
one place that sees all of them. They come from `tallies`, which triggers keep exact in every
writer's transaction, so a scrape costs the same at 10^3 and 10^7 jobs.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, generate_latest
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector
from sqlalchemy.orm import Session, sessionmaker

from service.observability import tallies

if TYPE_CHECKING:
    from service.mixing.cache import ResponseCache
    from service.mixing.index import EligibilityIndex

SCORING_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0)
JOB_STATES = ("queued", "running", "done", "failed")
EPISODE_STATUSES = ("queued", "scoring", "scored", "failed")


class _DatabaseCollector(Collector):
    def __init__(self, factory: sessionmaker[Session]) -> None:
        self._factory = factory

    def collect(self) -> Iterator[Metric]:
        # Kept by triggers in every writer's own transaction (migration 0020): a scrape
        # reads a few thousand rows at most, whatever the number of jobs and episodes.
        tally = tallies.current(self._factory)
        jobs = {k.removeprefix("jobs:"): n for k, n in tally.items() if k.startswith("jobs:")}
        episodes = {
            k.removeprefix("episodes:"): n for k, n in tally.items() if k.startswith("episodes:")
        }
        jobs = {k: n for k, n in jobs.items() if n or k in JOB_STATES}
        episodes = {k: n for k, n in episodes.items() if n or k in EPISODE_STATUSES}
        stored = tally.get("stored_bytes", 0.0)
        cumulative, below = [], 0.0
        for b in SCORING_BUCKETS:
            below += tally.get(f"scoring:le:{b!r}", 0.0)
            cumulative.append(below)
        count = below + tally.get("scoring:le:inf", 0.0)
        row = (count, tally.get("scoring:sum", 0.0), *cumulative)
        g = GaugeMetricFamily("winnow_jobs", "Jobs in the queue by state.", labels=["state"])
        for state in sorted(set(JOB_STATES) | set(jobs)):
            g.add_metric([state], float(jobs.get(state, 0)))
        yield g
        e = GaugeMetricFamily("winnow_episodes", "Episodes by status.", labels=["status"])
        for status in sorted(set(EPISODE_STATUSES) | set(episodes)):
            e.add_metric([status], float(episodes.get(status, 0)))
        yield e
        yield GaugeMetricFamily(
            "winnow_stored_bytes", "Bytes of episode MCAP stored.", value=float(stored or 0)
        )
        count, total = int(row[0] or 0), float(row[1] or 0.0)
        buckets = [(str(b), float(row[2 + i] or 0)) for i, b in enumerate(SCORING_BUCKETS)]
        buckets.append(("+Inf", float(count)))
        h = HistogramMetricFamily(
            "winnow_scoring_duration_seconds", "Time from claim to finish of completed jobs."
        )
        h.add_metric([], buckets, total)
        yield h


class _MixingCollector(Collector):
    """The API process's mixing index and manifest cache (each replica has its own)."""

    def __init__(self, index: EligibilityIndex, cache: ResponseCache) -> None:
        self._index, self._cache = index, cache

    def collect(self) -> Iterator[Metric]:
        episodes, nbytes, gen = self._index.size()
        yield GaugeMetricFamily(
            "winnow_mix_index_episodes", "Episodes held by the mixing index.", value=episodes
        )
        yield GaugeMetricFamily(
            "winnow_mix_index_bytes", "Bytes of the mixing index's columns.", value=nbytes
        )
        yield GaugeMetricFamily(
            "winnow_mix_index_generation", "Eligibility generation the index is at.", value=gen
        )
        yield CounterMetricFamily(
            "winnow_mix_index_loads", "Full loads of the mixing index.", value=self._index.loads
        )
        yield CounterMetricFamily(
            "winnow_mix_index_restores",
            "Loads of the mixing index from its saved file.",
            value=self._index.restores,
        )
        yield CounterMetricFamily(
            "winnow_mix_index_refreshed_rows",
            "Episodes re-read because a write stamped them.",
            value=self._index.refreshed_rows,
        )
        yield CounterMetricFamily(
            "winnow_mix_cache_hits", "Manifests answered from the cache.", value=self._cache.hits
        )


class ApiMetrics:
    def __init__(self, factory: sessionmaker[Session]) -> None:
        self.registry = CollectorRegistry()
        self.uploads = Counter(
            "winnow_uploads",
            "Upload requests by result (accepted, duplicate, rejected).",
            ["result"],
            registry=self.registry,
        )
        self.upload_bytes = Counter(
            "winnow_upload_bytes", "Bytes received in upload bodies.", registry=self.registry
        )
        self.registry.register(_DatabaseCollector(factory))

    def watch_mixing(self, index: EligibilityIndex, cache: ResponseCache) -> None:
        self.registry.register(_MixingCollector(index, cache))

    def render(self) -> bytes:
        return generate_latest(self.registry)

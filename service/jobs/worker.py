"""A quality worker: claim a job, decode the episode, run the scorers, store the metrics.

Workers are separate processes (`winnow worker`); `winnow serve` supervises N of them. While a
job runs, a heartbeat thread renews the lease every third of its length, so only a worker that
died or hung lets its lease expire.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.datasets.repository import (
    DEFAULT_OBSERVATION_TOPIC,
    get_config,
    mapping_of,
    policy_of,
)
from service.db.engine import reading, transaction
from service.db.models import Episode
from service.db.types import utcnow
from service.episodes.neardup import flag_twins as near_duplicates
from service.episodes.references import SharpnessReference
from service.episodes.repository import clear_results, mark_scored, relabel, store_result
from service.errors import Unprocessable
from service.events.repository import emit
from service.events.repository import prune as prune_events
from service.ingest.metadata import rederive
from service.jobs import queue
from service.mcapio.cameras import CameraSampler, resample
from service.mcapio.decode import DecodeError, decode_episode
from service.mcapio.reader import Limits
from service.observability import tallies
from service.observability.worker_http import WorkerMetrics
from service.scoring.camera import CAMERA, edge_windows
from service.scoring.registry import Context, Scorer, ScoreResult
from service.storage.blobs import BlobStore

log = logging.getLogger("winnow.worker")


class JobTimeout(Exception):
    pass


def _relabel(episode: Episode, labels: dict[str, Any] | None) -> dict[str, Any] | None:
    """The episode's labels re-derived from its stored Metadata records under the dataset's
    label config; None when nothing would change (or the episode predates stored records)."""
    extra = episode.extra or {}
    sources = extra.get("label_sources") or {}
    if episode.metadata_records is None or not (labels or sources):
        return None
    current = {
        "task": episode.task,
        "success": None if episode.success is None else str(episode.success).lower(),
        "embodiment": episode.embodiment,
        "robot_id": episode.robot_id,
        "operator": episode.operator,
    }
    try:
        meta = rederive(episode.metadata_records, episode.dataset, current, sources, labels)
    except Unprocessable:
        return None
    new = {
        "task": meta.task,
        "success": meta.success,
        "embodiment": meta.embodiment,
        "robot_id": meta.robot_id,
        "operator": meta.operator,
    }
    old = {**current, "success": episode.success}
    if new == old and meta.sources == sources and meta.notes == extra.get("label_notes", []):
        return None
    return {**new, "sources": meta.sources, "notes": meta.notes}


@contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise JobTimeout in this thread after `seconds` (SIGALRM: main thread only, which is
    where `winnow worker` runs jobs; elsewhere no limit is set)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(_signum: int, _frame: object) -> None:
        raise JobTimeout()

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@dataclass
class Outcome:
    job_id: int
    episode_id: str
    ok: bool
    error: str | None = None


class _Heartbeat:
    def __init__(self, factory: sessionmaker[Session], job_id: int, worker: str, lease_s: float):
        self._stop = threading.Event()
        self.lost = False
        self._args = (factory, job_id, worker, lease_s)
        self._thread = threading.Thread(target=self._run, name=f"lease-{job_id}", daemon=True)

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        factory, job_id, worker, lease_s = self._args
        while not self._stop.wait(lease_s / 3):
            try:
                with transaction(factory) as s:
                    if not queue.renew(s, job_id, worker, lease_s):
                        self.lost = True
                        log.warning("job %s: lease lost; its result will be discarded", job_id)
                        return
            except Exception:  # a transient DB error: try again next beat
                log.exception("job %s: lease renewal failed", job_id)


class Worker:
    def __init__(
        self,
        settings: Settings,
        factory: sessionmaker[Session],
        blobs: BlobStore,
        scorers: Sequence[Scorer],
        name: str | None = None,
        metrics: WorkerMetrics | None = None,
    ) -> None:
        self.settings = settings
        self.factory = factory
        self.blobs = blobs
        self.scorers = list(scorers)
        self.sharpness = SharpnessReference()
        self.name = name or f"{socket.gethostname()}:{os.getpid()}"
        self.limits = Limits(settings.max_chunk_bytes, settings.max_record_bytes)
        self._next_reap = 0.0
        self._idle = False
        self.metrics = metrics

    def run_once(self) -> Outcome | None:
        """Claim and process one job; None when nothing is claimable."""
        if self.metrics is not None:
            self.metrics.polled()
        # While idle, look with a read-only probe first; while busy, claim straight away.
        if self._idle and time.monotonic() < self._next_reap:
            with reading(self.factory) as s:
                if not queue.has_claimable(s):
                    return None
        with transaction(self.factory) as s:
            # Reaping scans for dead jobs; once per third of a lease is often enough.
            if time.monotonic() >= self._next_reap:
                queue.reap(s)
                # The events' retention window, a bounded batch at a time (docs/deploy.md).
                prune_events(
                    s,
                    older_than=utcnow()
                    - dt.timedelta(seconds=self.settings.event_retention_seconds),
                    keep=self.settings.event_retention_count,
                )
                # The /metrics tallies' deltas folded into their totals, so they stay few
                # even where nothing scrapes (service/observability/tallies.py).
                tallies.fold(s)
                self._next_reap = time.monotonic() + self.settings.lease_seconds / 3
            claimed = queue.claim(s, self.name, self.settings.lease_seconds)
        self._idle = claimed is None
        if claimed is None:
            return None
        if self.metrics is None:
            with _Heartbeat(self.factory, claimed.id, self.name, self.settings.lease_seconds):
                return self._process(claimed)
        self.metrics.busy.set(1)
        started = time.monotonic()
        try:
            with _Heartbeat(self.factory, claimed.id, self.name, self.settings.lease_seconds):
                outcome = self._process(claimed)
        finally:
            self.metrics.busy.set(0)
        self.metrics.job_seconds.observe(time.monotonic() - started)
        label = (
            "ok" if outcome.ok else ("lease_lost" if outcome.error == "lease lost" else "failed")
        )
        self.metrics.jobs.labels(label).inc()
        return outcome

    def run(self, *, until_empty: bool = False, stop: threading.Event | None = None) -> int:
        """Loop over jobs; with `until_empty`, return once none is claimable. Returns jobs run."""
        stop = stop or threading.Event()
        done = 0
        while not stop.is_set():
            if self.run_once() is not None:
                done += 1
                continue
            if until_empty:
                break
            stop.wait(self.settings.poll_seconds)
        return done

    def _process(self, claimed: queue.Claimed) -> Outcome:
        if claimed.kind != "score":
            return self._task(claimed)
        try:
            with reading(self.factory) as s:
                episode = s.get(Episode, claimed.episode_id)
                if episode is None:
                    raise LookupError(f"episode {claimed.episode_id} vanished")
                sha, dataset = episode.sha256, episode.dataset
                first_scoring = episode.scored_at is None
                cfg = get_config(s, dataset)
                mapping = mapping_of(cfg)
                labels = _relabel(episode, cfg.labels)
                task = labels["task"] if labels else episode.task
                success = labels["success"] if labels else episode.success
                ctx = Context(
                    episode.id,
                    task,
                    success,
                    policy_of(cfg),
                    observation_required=cfg.observation_topic != DEFAULT_OBSERVATION_TOPIC,
                )
                policy_version = cfg.policy_version or 1
            with time_limit(self.settings.job_timeout_seconds), self.blobs.local_file(sha) as path:
                decoded = decode_episode(
                    path, mapping, self.limits, cameras=CameraSampler(cfg.camera_topics)
                )
                if decoded.cameras:
                    with reading(self.factory) as s:
                        sharp = self.sharpness.get(s, dataset, decoded.cameras)
                    ctx = dataclasses.replace(ctx, camera_sharpness=sharp)
                results = [(scorer, scorer.score(decoded, ctx)) for scorer in self.scorers]
                # A flagged camera stretch is placed at the frame: every frame around its
                # edges is decoded (a few chunks more), then the cameras are judged again.
                windows = edge_windows(decoded, ctx) if decoded.cameras else {}
                if windows and resample(path, self.limits, decoded.cameras, windows):
                    results = [
                        (sc, sc.score(decoded, ctx) if sc is CAMERA else r) for sc, r in results
                    ]
        except JobTimeout:
            limit = self.settings.job_timeout_seconds
            return self._failed(
                claimed, f"stopped: the job ran past its time limit of {limit:g} s", permanent=True
            )
        except DecodeError as exc:
            # The file itself is bad: retrying cannot help.
            return self._failed(claimed, str(exc), permanent=True)
        except Exception as exc:
            log.error("job %s failed:\n%s", claimed.id, traceback.format_exc())
            return self._failed(claimed, f"{type(exc).__name__}: {exc}", permanent=False)
        with transaction(self.factory) as s:
            won = queue.complete(s, claimed.id, self.name, claimed.started_at)
            now = s.get(Episode, claimed.episode_id) if won else None
            moved = now is not None and now.dataset != dataset
            if moved:
                # Moved while it was scored: the move queued a rescore under the new
                # dataset's policy, whose result is the one that counts.
                log.info("job %s: episode moved while scored; result dropped", claimed.id)
            elif won:
                reasons: list[str] = []
                for scorer, result in results:
                    version = f"{scorer.version}.p{policy_version}"
                    if scorer.name == "signature":
                        # Its own row, not a vector (service/episodes/neardup.py); its flag is
                        # stored with the scorer's name, so a rescore's clearing removes it.
                        if not first_scoring:
                            store_result(
                                s, claimed.episode_id, dataset, scorer.name, version, ScoreResult()
                            )
                        reasons += near_duplicates(
                            s, claimed.episode_id, version, result, first=first_scoring
                        )
                        continue
                    if first_scoring and not (result.metrics or result.flags or result.vectors):
                        continue  # nothing to replace, nothing to add (no cameras, say)
                    store_result(
                        s,
                        claimed.episode_id,
                        dataset,
                        scorer.name,
                        version,
                        result,
                        replace=not first_scoring,
                    )
                    reasons += [f.reason for f in result.flags]
                if labels:
                    relabel(s, claimed.episode_id, labels)
                emit(s, "scored", claimed.episode_id, dataset, flags=sorted(set(reasons)))
                if reasons:
                    emit(s, "flagged", claimed.episode_id, dataset, reasons=sorted(set(reasons)))
                mark_scored(s, claimed.episode_id, decoded.decoding, len(decoded.cameras))
        if not won:
            # Our lease expired and another worker took the job: its result stands, not ours.
            log.warning("job %s: finished after losing the lease; result dropped", claimed.id)
            return Outcome(claimed.id, claimed.episode_id, ok=False, error="lease lost")
        return Outcome(claimed.id, claimed.episode_id, ok=True)

    def _task(self, claimed: queue.Claimed) -> Outcome:
        """A job about no one episode: learning a weight set, or writing an export."""
        from service.exports import job as export_job
        from service.weightsets import training

        payload = claimed.payload or {}
        if claimed.kind == training.KIND:
            limit = self.settings.job_timeout_seconds * 10  # it decodes many files

            def work() -> dict[str, Any]:
                return training.run(self.factory, self.blobs, self.limits, payload, claimed.id)

            store: Callable[[Session, dict[str, Any], dict[str, Any]], dict[str, Any]]
            store = training.store
        elif claimed.kind == export_job.KIND:
            limit = self.settings.export_timeout_seconds

            def work() -> dict[str, Any]:
                tmp = self.settings.data_dir / "tmp"
                return export_job.run(self.factory, self.blobs, self.limits, tmp, payload)

            store = export_job.store
        else:
            return self._failed(claimed, f"unknown job kind {claimed.kind!r}", permanent=True)
        try:
            with time_limit(limit):
                result = work()
        except JobTimeout:
            return self._failed(
                claimed, f"stopped: the job ran past its time limit of {limit:g} s", permanent=True
            )
        except (ValueError, KeyError) as exc:  # the request cannot be met: retrying won't help
            return self._failed(claimed, str(exc), permanent=True)
        except Exception as exc:
            log.error("job %s failed:\n%s", claimed.id, traceback.format_exc())
            return self._failed(claimed, f"{type(exc).__name__}: {exc}", permanent=False)
        with transaction(self.factory) as s:
            won = queue.complete(s, claimed.id, self.name, claimed.started_at)
            if won:
                queue.set_result(s, claimed.id, store(s, payload, result))
        return Outcome(claimed.id, "", ok=won, error=None if won else "lease lost")

    def _failed(self, claimed: queue.Claimed, error: str, *, permanent: bool) -> Outcome:
        with transaction(self.factory) as s:
            state = queue.fail(s, claimed, self.name, error, permanent=permanent)
            if state == "failed" and claimed.kind == "export":
                from service.exports import job as export_job

                export_job.failed(s, claimed.payload or {}, error)
            if state == "failed" and claimed.episode_id:
                clear_results(s, claimed.episode_id)
                episode = s.get(Episode, claimed.episode_id)
                if episode is not None:
                    emit(s, "failed", episode.id, episode.dataset, error=error)
        return Outcome(claimed.id, claimed.episode_id, ok=False, error=error)

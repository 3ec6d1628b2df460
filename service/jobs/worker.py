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

from sqlalchemy import select
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from service.config import Settings
from service.datasets.repository import (
    DEFAULT_OBSERVATION_TOPIC,
    get_config,
    mapping_of,
    pin_names,
    policy_of,
)
from service.db import generation
from service.db.engine import reading, transaction
from service.db.models import Episode
from service.db.types import utcnow
from service.episodes import neardup
from service.episodes.references import SharpnessReference
from service.episodes.repository import (
    ResultRows,
    clear_results,
    delete_results,
    mark_scored_many,
    relabel,
)
from service.episodes.repository import Scored as ScoredEpisode
from service.errors import Unprocessable
from service.events.repository import emit, emit_many
from service.events.repository import prune as prune_events
from service.ingest.metadata import rederive
from service.jobs import queue
from service.mcapio.cameras import CameraSampler, resample
from service.mcapio.decode import (
    DecodedEpisode,
    DecodeError,
    TopicMapping,
    decode_episode,
    fit_layout,
)
from service.mcapio.labels import LabelTopic, TopicLabel
from service.mcapio.reader import Limits
from service.observability import tallies
from service.observability.worker_http import WorkerMetrics
from service.scoring.camera import CAMERA, edge_windows
from service.scoring.registry import Context, Scorer, ScoreResult
from service.scoring.relative import JERK_METRIC
from service.storage.blobs import BlobStore

log = logging.getLogger("winnow.worker")


class JobTimeout(Exception):
    pass


@dataclass(frozen=True)
class _Labelling:
    """What re-deriving an episode's labels needs, read with its row: the labels can only be
    settled after decoding when the dataset reads one from a topic."""

    dataset: str
    records: list[dict[str, Any]] | None
    current: dict[str, str | None]
    success: bool | None
    sources: dict[str, str]
    notes: list[str]
    config: dict[str, Any] | None  # the dataset's `labels`
    topics: dict[str, LabelTopic]  # those read from topics

    @classmethod
    def of(cls, episode: Episode, labels: dict[str, Any] | None) -> _Labelling:
        extra = episode.extra or {}
        return cls(
            dataset=episode.dataset,
            records=episode.metadata_records,
            current={
                "task": episode.task,
                "success": None if episode.success is None else str(episode.success).lower(),
                "embodiment": episode.embodiment,
                "robot_id": episode.robot_id,
                "operator": episode.operator,
            },
            success=episode.success,
            sources=extra.get("label_sources") or {},
            notes=extra.get("label_notes") or [],
            config=labels,
            topics={
                label: LabelTopic(ref["topic"], ref.get("field"))
                for label, ref in (labels or {}).items()
                if "topic" in ref
            },
        )

    def relabel(self, read: dict[str, TopicLabel] | None = None) -> dict[str, Any] | None:
        """The episode's labels re-derived from its stored Metadata records (and the label
        topics as decoded, `read`) under the dataset's label config; None when nothing would
        change (or the episode predates stored records)."""
        if self.records is None or not (self.config or self.sources):
            return None
        topics = {k: (v.value, v.source) for k, v in (read or {}).items()}
        try:
            meta = rederive(
                self.records, self.dataset, self.current, self.sources, self.config, topics
            )
        except Unprocessable:
            return None
        notes = [*meta.notes, *(v.note for v in (read or {}).values() if v.note)]
        new = {
            "task": meta.task,
            "success": meta.success,
            "embodiment": meta.embodiment,
            "robot_id": meta.robot_id,
            "operator": meta.operator,
        }
        old = {**self.current, "success": self.success}
        if new == old and meta.sources == self.sources and notes == self.notes:
            return None
        return {**new, "sources": meta.sources, "notes": notes}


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


@dataclass
class _Scoring:
    """One claimed scoring job, read and ready to decode."""

    claimed: queue.Claimed
    sha: str
    dataset: str
    first_scoring: bool
    mapping: Any
    camera_topics: Any
    labels: dict[str, Any] | None
    ctx: Context
    policy_version: int
    labelling: _Labelling | None = None  # set where a label is read from a topic


@dataclass
class _Scored:
    job: _Scoring
    results: list[tuple[Scorer, ScoreResult]]
    decoding: dict[str, Any] | None
    cameras: int


# A batch is sized so that its jobs take about this long: large enough to share a claim's and
# a finish's statements among many small episodes, small enough that a camera episode's
# seconds of decoding go alone (their results are not held back behind others).
BATCH_SECONDS = 0.25
DB_RETRY_MAX_S = 30.0  # the longest wait between tries while the database is failing


def batch_for(job_seconds: float | None, most: int) -> int:
    """How many scoring jobs to claim at once, from the running mean of their time: as many as
    fit in BATCH_SECONDS, at most `most`; one until a job has been timed."""
    if job_seconds is None:
        return 1
    return max(1, min(most, int(BATCH_SECONDS / max(job_seconds, 1e-4))))


class _Heartbeat:
    def __init__(
        self, factory: sessionmaker[Session], job_ids: list[int], worker: str, lease_s: float
    ):
        self._stop = threading.Event()
        self._args = (factory, job_ids, worker, lease_s)
        self._thread = threading.Thread(target=self._run, name=f"lease-{job_ids[0]}", daemon=True)

    def __enter__(self) -> _Heartbeat:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        factory, job_ids, worker, lease_s = self._args
        while not self._stop.wait(lease_s / 3):
            try:
                with transaction(factory) as s:
                    held = queue.renew_many(s, job_ids, worker, lease_s)
                if held < len(job_ids):
                    # The finish's guarded UPDATE drops the results of the lost ones.
                    log.warning("jobs %s: %d lease(s) lost", job_ids, len(job_ids) - held)
                if held == 0:
                    return
            except Exception:  # a transient DB error: try again next beat
                log.exception("jobs %s: lease renewal failed", job_ids)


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
        self._job_seconds: float | None = None  # a running mean of scoring jobs' time
        # (dataset, role, mapping) -> the dimension order pinned, for one batch's jobs
        self._pins: dict[tuple[str, str, TopicMapping], tuple[str, ...]] = {}

    def run_once(self) -> Outcome | None:
        """Claim and process one job; None when nothing is claimable."""
        outcomes = self.run_batch(1)
        return outcomes[0] if outcomes else None

    def run_batch(self, limit: int | None = None) -> list[Outcome]:
        """Claim up to `limit` jobs (default: `batch_size()`) and process them; their results
        commit together. Empty when nothing is claimable."""
        if self.metrics is not None:
            self.metrics.polled()
        # While idle, look with a read-only probe first; while busy, claim straight away.
        if self._idle and time.monotonic() < self._next_reap:
            with reading(self.factory) as s:
                if not queue.has_claimable(s):
                    return []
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
            limit = limit or batch_for(self._job_seconds, self.settings.claim_batch)
            claims = queue.claim_many(s, self.name, self.settings.lease_seconds, limit)
            # What scoring needs is read in the claim's transaction: one transaction less per
            # batch, which counts where a worker keeping up with uploads claims one at a time.
            prepared = self._prepare_all(s, claims) if claims and claims[0].kind == "score" else ()
        self._idle = not claims
        if not claims:
            return []
        if self.metrics is not None:
            self.metrics.busy.set(1)
        started = time.monotonic()
        try:
            ids = [c.id for c in claims]
            with _Heartbeat(self.factory, ids, self.name, self.settings.lease_seconds):
                if claims[0].kind != "score":
                    outcomes = [self._task(claims[0])]
                else:
                    outcomes = self._score_all(claims, *prepared)
        finally:
            if self.metrics is not None:
                self.metrics.busy.set(0)
        each = (time.monotonic() - started) / len(claims)
        if claims[0].kind == "score":
            self._job_seconds = (
                each if self._job_seconds is None else (0.7 * self._job_seconds + 0.3 * each)
            )
        if self.metrics is not None:
            for outcome in outcomes:
                self.metrics.job_seconds.observe(each)
                label = (
                    "ok"
                    if outcome.ok
                    else ("lease_lost" if outcome.error == "lease lost" else "failed")
                )
                self.metrics.jobs.labels(label).inc()
        return outcomes

    def run(
        self,
        *,
        until_empty: bool = False,
        stop: threading.Event | None = None,
        wake: threading.Event | None = None,
    ) -> int:
        """Loop over jobs; with `until_empty`, return once none is claimable. Returns jobs run.

        A database error (a dropped connection, a failover, a deadlock PostgreSQL broke by
        aborting this side) ends the loop with `until_empty`; otherwise the worker waits and
        goes on, backing off up to DB_RETRY_MAX_S: the jobs it held come back to the queue
        when their leases expire, as if it had died, but the process stays up.

        While idle it looks again every `poll_seconds`, or as soon as `wake` is set (the API's
        doorbell, service/jobs/doorbell.py; whoever sets `stop` sets `wake` too)."""
        stop = stop or threading.Event()
        wake = wake or stop
        done = 0
        wait = self.settings.poll_seconds
        while not stop.is_set():
            try:
                outcomes = self.run_batch()
            except DBAPIError:
                if until_empty:
                    raise
                log.exception("the database failed; trying again in %.1f s", wait)
                stop.wait(wait)
                wait = min(DB_RETRY_MAX_S, wait * 2)
                continue
            wait = self.settings.poll_seconds
            if outcomes:
                done += len(outcomes)
                continue
            if until_empty:
                break
            # A ring after this clear is seen at the next wait; one before it came after a
            # commit the coming claim sees.
            wake.wait(self.settings.poll_seconds)
            if wake is not stop:
                wake.clear()
        return done

    def _prepare_all(
        self, s: Session, claims: list[queue.Claimed]
    ) -> tuple[list[_Scoring], list[queue.Claimed]]:
        """The claimed episodes' scoring jobs, and the claims whose episode is gone."""
        episodes = {
            e.id: e
            for e in s.scalars(
                select(Episode).where(Episode.id.in_([c.episode_id for c in claims]))
            )
        }
        configs: dict[str, Any] = {}
        jobs, missing = [], []
        for c in claims:
            episode = episodes.get(c.episode_id)
            if episode is None:
                missing.append(c)
                continue
            if episode.dataset not in configs:
                configs[episode.dataset] = get_config(s, episode.dataset)
            jobs.append(self._prepare(c, episode, configs[episode.dataset]))
        return jobs, missing

    def _score_all(
        self, claims: list[queue.Claimed], jobs: list[_Scoring], missing: list[queue.Claimed]
    ) -> list[Outcome]:
        """Decode and score each claimed episode, then store every result in one transaction.
        A job that fails fails alone."""
        outcomes: dict[int, Outcome] = {}
        self._pins.clear()
        for c in missing:
            error = f"LookupError: episode {c.episode_id} vanished"
            outcomes[c.id] = self._failed(c, error, permanent=False)
        scored = []
        for job in jobs:
            done = self._score(job)
            if isinstance(done, Outcome):
                outcomes[job.claimed.id] = done
            else:
                scored.append(done)
        if len(scored) > 1:
            try:
                stored = self._store(scored)
            except Exception:
                # One episode's rows could not be written: write the others one at a time.
                log.exception("storing %d results together failed; one at a time", len(scored))
                stored = [o for one in scored for o in self._store([one])]
        elif scored:
            stored = self._store(scored)
        else:
            stored = []
        outcomes.update((o.job_id, o) for o in stored)
        return [outcomes[c.id] for c in claims]

    def _prepare(self, claimed: queue.Claimed, episode: Episode, cfg: Any) -> _Scoring:
        labelling = _Labelling.of(episode, cfg.labels)
        labels = labelling.relabel()
        return _Scoring(
            claimed=claimed,
            sha=episode.sha256,
            dataset=episode.dataset,
            first_scoring=episode.scored_at is None,
            mapping=mapping_of(cfg),
            camera_topics=cfg.camera_topics,
            labels=labels,
            ctx=Context(
                episode.id,
                labels["task"] if labels else episode.task,
                labels["success"] if labels else episode.success,
                policy_of(cfg),
                observation_required=cfg.observation_topic != DEFAULT_OBSERVATION_TOPIC,
            ),
            policy_version=cfg.policy_version or 1,
            labelling=labelling if labelling.topics else None,
        )

    def _score(self, job: _Scoring) -> _Scored | Outcome:
        """Decode and score one episode (no database writes); an Outcome when it failed."""
        claimed, ctx = job.claimed, job.ctx
        try:
            with (
                time_limit(self.settings.job_timeout_seconds),
                self.blobs.local_file(job.sha) as path,
            ):
                decoded = decode_episode(
                    path,
                    job.mapping,
                    self.limits,
                    cameras=CameraSampler(job.camera_topics),
                    labels=job.labelling.topics if job.labelling else None,
                )
                if job.labelling is not None:
                    job, ctx = self._topic_labels(job, decoded)
                self._in_pinned_order(job, decoded)
                if decoded.cameras:
                    with reading(self.factory) as s:
                        sharp = self.sharpness.get(s, job.dataset, decoded.cameras)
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
        return _Scored(job, results, decoded.decoding, len(decoded.cameras))

    @staticmethod
    def _topic_labels(job: _Scoring, decoded: DecodedEpisode) -> tuple[_Scoring, Context]:
        """The job with the labels its label topics gave, and the context it is scored in
        (a success read from a topic decides `failed_episode`)."""
        labelling = job.labelling
        assert labelling is not None
        # Settled now, with the topics read: what was derived before decoding (without them)
        # is replaced, including by "no change" when the episode already holds these labels.
        labels = labelling.relabel(decoded.labels)
        task = labels["task"] if labels else labelling.current["task"] or ""
        success = labels["success"] if labels else labelling.success
        ctx = dataclasses.replace(job.ctx, task=task, success=success)
        return dataclasses.replace(job, labels=labels, ctx=ctx), ctx

    def _in_pinned_order(self, job: _Scoring, decoded: DecodedEpisode) -> None:
        """Where the dataset has no dimension order yet for a role, pin this episode's (in a
        short transaction of its own), then read the episode in the order pinned: another
        worker may have pinned a moment before."""
        for role, m in job.mapping.items():
            names = list(decoded.streams[role].names) if role in decoded.streams else []
            if m.names is not None or role in decoded.missing or not names:
                continue
            key = (job.dataset, role, m)
            if role in decoded.missing_joined:  # an incomplete stream pins nothing
                fit_layout(decoded, role, self._pins.get(key))
                continue
            pinned = self._pins.get(key)
            if pinned is None:
                pinned = self._pin(job.dataset, role, m, names)
                if pinned is None:  # the mapping changed meanwhile; its rescore decides
                    continue
                self._pins[key] = pinned
            fit_layout(decoded, role, pinned)

    def _pin(
        self, dataset: str, role: str, m: TopicMapping, names: list[str]
    ) -> tuple[str, ...] | None:
        for attempt in range(2):
            try:
                with transaction(self.factory) as s:
                    return pin_names(s, dataset, role, m, names)
            except IntegrityError:  # another worker made the dataset's config row first
                if attempt:
                    raise
        return None

    def _store(self, batch: list[_Scored]) -> list[Outcome]:
        """Finish the jobs and store their results, in one transaction."""
        claims = [b.job.claimed for b in batch]
        with transaction(self.factory) as s:
            won = queue.complete_many(s, [c.id for c in claims], self.name, claims[0].started_at)
            ids = [c.episode_id for c in claims if c.id in won]
            now = {
                r.id: r.dataset
                for r in s.execute(select(Episode.id, Episode.dataset).where(Episode.id.in_(ids)))
            }
            rows = ResultRows()
            events: list[tuple[str, str, str, dict[str, Any]]] = []
            finished: list[ScoredEpisode] = []
            relabels: list[tuple[str, dict[str, Any]]] = []
            kept = []
            for b in batch:
                job = b.job
                if job.claimed.id not in won:
                    continue
                if now.get(job.claimed.episode_id) != job.dataset:
                    # Moved while it was scored: the move queued a rescore under the new
                    # dataset's policy, whose result is the one that counts.
                    log.info("job %s: episode moved while scored; result dropped", job.claimed.id)
                    continue
                kept.append(b)
            signatures = []
            for b in kept:
                job = b.job
                for scorer, result in b.results:
                    if not job.first_scoring:
                        delete_results(s, job.claimed.episode_id, scorer.name)
                    if scorer.name == "signature":
                        version = f"{scorer.version}.p{job.policy_version}"
                        signatures.append(
                            (job.claimed.episode_id, version, result, job.first_scoring)
                        )
            # Its own rows, not a vector, stored for the whole batch at once so that twins in
            # one batch find each other (service/episodes/neardup.py); its flags are stored
            # with the scorer's name, so a rescore's clearing removes them.
            twins = neardup.store_signatures(s, signatures)
            for b in kept:
                job = b.job
                episode_id, dataset = job.claimed.episode_id, job.dataset
                reasons: list[str] = ["near_duplicate"] if episode_id in twins.flagged else []
                for scorer, result in b.results:
                    if scorer.name == "signature":
                        continue
                    version = f"{scorer.version}.p{job.policy_version}"
                    rows.add(episode_id, dataset, scorer.name, version, result)
                    reasons += [f.reason for f in result.flags]
                if job.labels:
                    relabels.append((episode_id, job.labels))
                flags = sorted(set(reasons))
                events.append(("scored", episode_id, dataset, {"flags": flags}))
                if reasons:
                    events.append(("flagged", episode_id, dataset, {"reasons": flags}))
                metrics = {k: v for _, r in b.results for k, v in r.metrics.items()}
                finished.append(
                    ScoredEpisode(
                        episode_id,
                        b.decoding,
                        b.cameras,
                        length=metrics.get("length"),
                        jerk=metrics.get(JERK_METRIC),
                        duration=metrics.get("duration_s"),
                    )
                )
            rows.insert(s)
            emit_many(s, events)
            mark_scored_many(s, finished)  # late: the counter's lock lasts the commit only
            # After the bump, as every writer does (the counter row, then episode rows,
            # service/db/generation.py): labels changed first could deadlock with a review.
            for episode_id, labels in relabels:
                relabel(s, episode_id, labels)
            # Episodes stored before whose earlier twin this batch brought: flagged now, and
            # stamped so that the mixing index reads their flags again.
            if later := neardup.flag_later(s, twins.later):
                generation.bump(s, later)
                query = select(Episode.id, Episode.dataset).where(Episode.id.in_(later))
                datasets = {r.id: r.dataset for r in s.execute(query)}
                emit_many(
                    s,
                    [("flagged", e, datasets[e], {"reasons": ["near_duplicate"]}) for e in later],
                )
        out = []
        for c in claims:
            if c.id in won:
                out.append(Outcome(c.id, c.episode_id, ok=True))
            else:
                # Our lease expired and another worker took the job: its result stands.
                log.warning("job %s: finished after losing the lease; result dropped", c.id)
                out.append(Outcome(c.id, c.episode_id, ok=False, error="lease lost"))
        return out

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

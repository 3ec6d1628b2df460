"""Dataset operations: each opens its transaction, reads through the repository and the
statistics module, and hands arrays to the pure cores (report, compare, normalisation)."""

from __future__ import annotations

from typing import Any

from service.datasets import repository, statistics
from service.datasets.compare import compare, normalisation
from service.datasets.report import build_report
from service.datasets.schemas import DatasetConfigIn, DatasetConfigOut, DatasetSummary, PolicyOut
from service.db.engine import reading, transaction
from service.errors import NotFound
from service.jobs.queue import enqueue_rescore
from service.runtime import Runtime
from service.scoring.policy import Policy


def _exists(s: Any, name: str) -> None:
    if not repository.has_episodes(s, name):
        raise NotFound(f"no episodes in dataset {name!r}")


def summaries(rt: Runtime) -> list[DatasetSummary]:
    with reading(rt.factory) as s:
        by = repository.status_counts(s)
        return [
            DatasetSummary(
                name=name,
                episodes=sum(st.values()),
                by_status=st,
                policy_version=repository.get_config(s, name).policy_version or 1,
            )
            for name, st in sorted(by.items())
        ]


def compare_datasets(rt: Runtime, a: str, b: str, seed: int) -> dict[str, Any]:
    with reading(rt.factory) as s:
        samples = []
        for name in (a, b):
            _exists(s, name)
            rows, _n = statistics.vectors(
                s, name, "action_sample", sample=statistics.SAMPLE_EPISODES, seed=seed
            )
            samples.append(statistics.stack_samples(rows, _dims(s, name)))
    return compare(samples[0], samples[1], a, b)


def _dims(s: Any, name: str) -> int:
    stacked = statistics.moments_rows(s, name, sample=50)
    return stacked.shape[1] // 5 if stacked.size else 0


def report(rt: Runtime, name: str) -> dict[str, Any]:
    with reading(rt.factory) as s:
        _exists(s, name)
        return build_report(statistics.report_input(s, name))


def normalization(rt: Runtime, name: str) -> dict[str, Any]:
    """Mean/std/min/max (exact) and q01/q99 (sampled) over scored, unflagged episodes."""
    with reading(rt.factory) as s:
        _exists(s, name)
        stacked = statistics.moments_rows(s, name, unflagged=True)
        dims = stacked.shape[1] // 5 if stacked.size else 0
        rows, _n = statistics.vectors(
            s, name, "action_sample", unflagged=True, sample=statistics.SAMPLE_EPISODES
        )
        names = statistics.dimension_names(s, name).get("action", [])
    return {"dataset": name, **normalisation(stacked, statistics.stack_samples(rows, dims), names)}


def config(rt: Runtime, name: str) -> DatasetConfigOut:
    with reading(rt.factory) as s:
        return DatasetConfigOut.model_validate(repository.get_config(s, name))


def set_config(rt: Runtime, name: str, body: DatasetConfigIn) -> DatasetConfigOut:
    """Store the mapping and queue a rescore of the dataset, in one transaction."""
    with transaction(rt.factory) as s:
        row = repository.put_config(
            s,
            name,
            action_topic=body.action_topic,
            action_field=body.action_field or None,
            observation_topic=body.observation_topic,
            observation_field=body.observation_field or None,
            labels={k: v.model_dump() for k, v in body.labels.items()} if body.labels else None,
        )
        enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)
        return DatasetConfigOut.model_validate(row)


def policy(rt: Runtime, name: str) -> PolicyOut:
    with reading(rt.factory) as s:
        cfg = repository.get_config(s, name)
        return PolicyOut(
            dataset=name, version=cfg.policy_version or 1, policy=repository.policy_of(cfg)
        )


def set_policy(rt: Runtime, name: str, body: Policy) -> PolicyOut:
    with transaction(rt.factory) as s:
        cfg = repository.put_policy(s, name, body)
        jobs = enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)
        return PolicyOut(dataset=name, version=cfg.policy_version, policy=body, rescore_jobs=jobs)


def rescore(rt: Runtime, name: str) -> int:
    with transaction(rt.factory) as s:
        _exists(s, name)
        return enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)

"""Dataset operations: each opens its transaction, reads through the repository and the
statistics module, and hands arrays to the pure cores (report, compare, normalisation)."""

from __future__ import annotations

import dataclasses
from typing import Any

from service.datasets import repository, statistics
from service.datasets.compare import compare, normalisation
from service.datasets.report import build_report
from service.datasets.schemas import (
    ConfigCheck,
    DatasetConfigIn,
    DatasetConfigOut,
    DatasetSummary,
    EpisodeDecodes,
    PolicyOut,
)
from service.db.engine import reading, transaction
from service.errors import NotFound, Unprocessable
from service.jobs.queue import enqueue_rescore
from service.mcapio.decode import DecodeError, TopicMapping, decode_episode
from service.mcapio.labels import LabelTopic
from service.mcapio.reader import Limits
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


def report(
    rt: Runtime, name: str, judge: statistics.Judge = statistics.judgements
) -> dict[str, Any]:
    with reading(rt.factory) as s:
        _exists(s, name)
        return build_report(statistics.report_input(s, name, judge))


def normalization(
    rt: Runtime, name: str, judge: statistics.Judge = statistics.judgements
) -> dict[str, Any]:
    """Mean/std/min/max (exact) and q01/q99 (sampled) over scored, unflagged episodes."""
    with reading(rt.factory) as s:
        _exists(s, name)
        stacked = statistics.moments_rows(s, name, unflagged=True, judge=judge)
        dims = stacked.shape[1] // 5 if stacked.size else 0
        rows, _n = statistics.vectors(
            s,
            name,
            "action_sample",
            unflagged=True,
            sample=statistics.SAMPLE_EPISODES,
            judge=judge,
        )
        names = statistics.dimension_names(s, name).get("action", [])
    return {"dataset": name, **normalisation(stacked, statistics.stack_samples(rows, dims), names)}


CHECK_EPISODES = 20  # stored episodes a mapping is tried on before it is stored


def config(rt: Runtime, name: str) -> DatasetConfigOut:
    """The stored config, or the convention's defaults for a dataset that has episodes; a
    name with neither is a 404 (a typo must not read as "defaults")."""
    with reading(rt.factory) as s:
        if repository.stored_config(s, name) is None and not repository.has_episodes(s, name):
            raise NotFound(f"no dataset {name!r}: it has no episodes and no stored config")
        return DatasetConfigOut.model_validate(repository.get_config(s, name))


def _given(body: DatasetConfigIn) -> dict[str, TopicMapping]:
    """`body`'s mapping as given: a role's names None where the body leaves them out."""
    out = {}
    for role in ("action", "observation"):
        names = getattr(body, f"{role}_names")
        joined = getattr(body, f"{role}_join") or []
        out[role] = TopicMapping(
            getattr(body, f"{role}_topic"),
            getattr(body, f"{role}_field") or None,
            tuple(names) if names else None,
            tuple(TopicMapping(j.topic, j.field or None, fill=j.fill) for j in joined),
            drop=tuple(getattr(body, f"{role}_drop") or ()),
            clock=_clock(getattr(body, f"{role}_clock")),
        )
    return out


def _clock(given: str | None) -> str | None:
    return None if given in (None, "log_time") else given


def _mapping(s: Any, name: str, body: DatasetConfigIn) -> dict[str, TopicMapping]:
    """`body`'s mapping, with each role's dimension order: the body's, or the one pinned so
    far where the role reads the same topics and fields (as `repository.put_config` keeps)."""
    stored = repository.mapping_of(repository.get_config(s, name))
    return {
        role: dataclasses.replace(m, names=stored[role].names)
        if m.names is None and stored[role].same_source(m)
        else m
        for role, m in _given(body).items()
    }


def check_config(
    rt: Runtime, name: str, body: DatasetConfigIn
) -> tuple[list[EpisodeDecodes], dict[str, TopicMapping]]:
    """What the dataset's most recent stored episodes decode to under `body`'s mapping, and
    that mapping (with each role's dimension order as it would be kept)."""
    limits = Limits(rt.settings.max_chunk_bytes, rt.settings.max_record_bytes)
    with reading(rt.factory) as s:
        mapping = _mapping(s, name, body)
        files = repository.recent_files(s, name, CHECK_EPISODES)
    topics: dict[str, LabelTopic] = {
        label: LabelTopic(ref.topic, ref.field)
        for label, ref in (body.labels or {}).items()
        if ref.topic is not None
    }
    out = []
    for eid, sha in files:
        try:
            with rt.blobs.local_file(sha) as path:
                ep = decode_episode(path, mapping, limits, labels=topics)
        except DecodeError as exc:
            out.append(
                EpisodeDecodes(
                    episode_id=eid,
                    ok=False,
                    error=str(exc),
                    missing=[],
                    dims={},
                    names={},
                    topics=[],
                )
            )
            continue
        present = {r: st for r, st in ep.streams.items() if r not in ep.missing}
        out.append(
            EpisodeDecodes(
                episode_id=eid,
                ok=bool(present),
                error=None if present else "no mapped topic has a message",
                missing=ep.missing
                + [f"{t} (joined to {r})" for r, ts in ep.missing_joined.items() for t in ts],
                dims={r: int(st.values.shape[1]) for r, st in present.items()},
                names={r: list(st.names) for r, st in present.items()},
                topics=ep.topics,
                mismatched=ep.mismatched,
                labels={label: got.value for label, got in ep.labels.items()},
                label_notes=[got.note for got in ep.labels.values() if got.note],
            )
        )
    return out, mapping


def set_config(
    rt: Runtime, name: str, body: DatasetConfigIn, *, dry_run: bool = False
) -> DatasetConfigOut:
    """Try the mapping on the dataset's stored episodes; store it (and queue a rescore, in one
    transaction) unless it is a dry run or no stored episode decodes under it."""
    episodes, mapping = check_config(rt, name, body)
    check = ConfigCheck(
        checked=len(episodes),
        decodes=sum(e.ok for e in episodes),
        episodes=episodes,
        applied=False,
    )
    if dry_run:
        # The config as it would be stored: an order the body leaves out is kept while the
        # role reads the same topics (and the check above read the episodes in it).
        effective = {
            f"{role}_names": list(m.names) if m.names is not None else None
            for role, m in mapping.items()
        }
        return DatasetConfigOut(name=name, **{**body.model_dump(), **effective}, check=check)
    if episodes and not check.decodes:
        first = next(e for e in episodes if not e.ok)
        raise Unprocessable(
            f"none of the {len(episodes)} most recent episodes of {name!r} decodes under this "
            f"mapping (e.g. {first.episode_id}: {first.error}; its topics: "
            f"{', '.join(first.topics) or 'unknown'}); nothing was changed — try ?dry_run=true",
            detail=check.model_dump(mode="json"),
        )
    for role, names in (("action", body.action_names), ("observation", body.observation_names)):
        tried = [e for e in episodes if e.ok and role in e.names]
        if names and tried and all(role in e.mismatched for e in tried):
            raise Unprocessable(
                f"none of the {len(tried)} most recent episodes of {name!r} that decode fits "
                f"these {role}_names (e.g. {tried[0].episode_id}: {tried[0].mismatched[role]}; "
                f"its names: {', '.join(tried[0].names[role][:12])}); nothing was changed — "
                "try ?dry_run=true",
                detail=check.model_dump(mode="json"),
            )
    with transaction(rt.factory) as s:
        row = repository.put_config(
            s,
            name,
            _given(body),
            labels={k: v.model_dump() for k, v in body.labels.items()} if body.labels else None,
            camera_topics=body.camera_topics,
        )
        enqueue_rescore(s, max_attempts=rt.settings.max_attempts, dataset=name)
        out = DatasetConfigOut.model_validate(row)
    out.check = check.model_copy(update={"applied": True})
    return out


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

"""Learning a weight set, as a job of the queue (kind `learn_weights`): gather each group's
behaviour-cloning pairs from a bounded, seeded sample of its eligible episodes' stored files,
run the learner (service/weightsets/learn.py), store the result as the set's next version with
its provenance."""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from service.datasets.repository import get_config, mapping_of
from service.db.engine import reading
from service.mcapio.decode import DecodeError, decode_episode
from service.mcapio.reader import Limits
from service.mixing.eligibility import Filters, pools
from service.mixing.groups import BY_DATASET
from service.mixing.index import EligibilityIndex
from service.storage.blobs import BlobStore
from service.weightsets import repository
from service.weightsets.learn import GroupData, learn, pairs

KIND = "learn_weights"
EPISODES_PER_GROUP = 24  # decoded per group: the proxy is linear, a few thousand rows do
ROWS_PER_EPISODE = 200


def _sample(
    session: Session, group_by: str, datasets: list[str], per_group: int, seed: int
) -> dict[str, list[tuple[str, str]]]:
    """Group -> [(dataset, sha256)] of a seeded sample of its eligible episodes."""
    snap = EligibilityIndex(autosave=False).snapshot(session)
    members: dict[str, list[tuple[str, str]]] = {}
    for pool in pools(session, snap, Filters(datasets=tuple(datasets), group_by=group_by)):
        if group_by == BY_DATASET:
            labels = [pool.dataset] * len(pool)
        elif group_by == "task":
            labels = [pool.task_names[int(c)] for c in pool.tasks]
        else:
            codes = pool.groups if pool.groups is not None else np.empty(0, np.int32)
            labels = [pool.group_names[int(c)] for c in codes]
        for label, sha in zip(labels, pool.sha256.tolist(), strict=True):
            members.setdefault(label, []).append((pool.dataset, sha.decode()))
    rng = np.random.default_rng([seed, 0x5A3])
    return {
        g: [eps[i] for i in sorted(rng.permutation(len(eps))[:per_group].tolist())]
        for g, eps in sorted(members.items())
    }


def _episode_pairs(path: Any, mapping: Any, limits: Limits, rng: np.random.Generator) -> GroupData:
    decoded = decode_episode(path, mapping, limits)
    action = decoded.streams.get("action")
    if action is None or action.values.shape[0] < 2:
        return pairs(np.empty((0, 1)), None)
    obs = decoded.streams.get("observation")
    state = None
    if obs is not None and obs.values.shape[0]:
        at = np.searchsorted(obs.log_time_ns, action.log_time_ns, side="right") - 1
        state = obs.values[np.clip(at, 0, obs.values.shape[0] - 1)]
    data = pairs(action.values, state)
    keep = np.isfinite(data.inputs).all(axis=1) & np.isfinite(data.targets).all(axis=1)
    rows = np.flatnonzero(keep)
    if rows.size > ROWS_PER_EPISODE:
        rows = np.sort(rng.choice(rows, ROWS_PER_EPISODE, replace=False))
    return GroupData(data.inputs[rows], data.targets[rows])


def run(
    factory: sessionmaker[Session],
    blobs: BlobStore,
    limits: Limits,
    payload: dict[str, Any],
    job_id: int,
) -> dict[str, Any]:
    name, group_by = str(payload["name"]), str(payload.get("group_by") or BY_DATASET)
    steps, seed = int(payload.get("steps", 50)), int(payload.get("seed", 0))
    with reading(factory) as s:
        sample = _sample(s, group_by, list(payload.get("datasets") or []), EPISODES_PER_GROUP, seed)
        datasets = sorted({d for eps in sample.values() for d, _ in eps})
        mappings = {d: mapping_of(get_config(s, d)) for d in datasets}
    rng = np.random.default_rng([seed, 0x5A4])
    data: dict[str, list[GroupData]] = {}
    skipped = 0
    for group, eps in sample.items():
        for dataset, sha in eps:
            try:
                with blobs.local_file(sha) as path:
                    data.setdefault(group, []).append(
                        _episode_pairs(path, mappings[dataset], limits, rng)
                    )
            except DecodeError:
                skipped += 1  # scored once, so rare: a mapping changed since
    learned = learn(data, steps=steps, seed=seed)
    provenance = {
        "method": "excess-loss reweighting with a shared linear BC proxy (docs/mixing.md)",
        "steps": steps,
        "seed": seed,
        "episodes": {g: len(eps) for g, eps in sample.items()},
        "rows": learned.rows,
        "skipped_episodes": skipped,
        "reference_loss": learned.reference_loss,
        "final_excess_loss": learned.excess,
        "final_weights": learned.final,
        "job": job_id,
    }
    return {
        "name": name,
        "group_by": group_by,
        "weights": learned.weights,
        "provenance": provenance,
    }


def store(session: Session, payload: dict[str, Any], learned: dict[str, Any]) -> dict[str, Any]:
    """The learned weights as the set's next version, in the transaction that finishes the
    job (so a job whose lease was lost and re-run stores one version, not two)."""
    row = repository.add(
        session,
        learned["name"],
        learned["group_by"],
        learned["weights"],
        source="learned by Winnow's CPU proxy",
        notes=str(payload.get("notes") or ""),
        created_by=str(payload.get("created_by") or ""),
        provenance=learned["provenance"],
    )
    return {"weight_set": row.name, "version": row.version}

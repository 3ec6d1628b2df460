"""Per-dataset normalisation statistics of the episodes a manifest chose.

Exact mean, std, min and max per action dimension come from the chosen episodes' stored sums
(each episode counted once, however often it repeats); q01 and q99 come from the action
samples of at most 2,000 of them. The per-episode sums are read once per cached pool.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.datasets.compare import normalisation
from service.db.models import EpisodeVector
from service.db.rows import fetch_tuples
from service.mixing.manifest import Plan, Pool

QUANTILE_EPISODES = 2000


def _stats_of(session: Session, pool: Pool) -> np.ndarray | None:
    """(len(pool), 1 + 4d) action_stats aligned to the pool, or None when widths differ."""
    cached = getattr(pool, "_stats", None)
    if cached is not None:
        return cached if cached.size else None
    rows = fetch_tuples(
        session,
        select(EpisodeVector.episode_id, EpisodeVector.data).where(
            EpisodeVector.dataset == pool.dataset, EpisodeVector.name == "action_stats"
        ),
    )
    by_id = {eid.encode(): data for eid, data in rows}
    blobs = [by_id.get(eid) for eid in pool.ids.tolist()]
    widths = {len(b) for b in blobs if b is not None}
    if len(widths) != 1 or any(b is None for b in blobs):
        pool._stats = np.empty(0)  # type: ignore[attr-defined]
        return None
    width = widths.pop() // 8
    stats = np.frombuffer(b"".join(blobs), dtype="<f8").reshape(len(blobs), width)  # type: ignore[arg-type]
    pool._stats = stats  # type: ignore[attr-defined]
    return stats


def for_plan(session: Session, pl: Plan, pools: list[Pool]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for i, pool in enumerate(pools):
        chosen = np.unique(pl.position[pl.pool_index == i])
        if chosen.size == 0:
            continue
        stats = _stats_of(session, pool)
        if stats is None:
            out[pool.dataset] = {
                "episodes": int(chosen.size),
                "dims": 0,
                "per_dim": [],
                "note": "action widths differ or statistics are missing",
            }
            continue
        d = (stats.shape[1] - 1) // 4
        pick = chosen
        if pick.size > QUANTILE_EPISODES:
            rng = np.random.default_rng([pick.size, 0xA11])
            pick = np.sort(rng.choice(pick, QUANTILE_EPISODES, replace=False))
        ids = [eid.decode() for eid in pool.ids[pick].tolist()]
        samples: list[np.ndarray] = []
        for k in range(0, len(ids), 500):
            rows = fetch_tuples(
                session,
                select(EpisodeVector.data).where(
                    EpisodeVector.dataset == pool.dataset,
                    EpisodeVector.name == "action_sample",
                    EpisodeVector.episode_id.in_(ids[k : k + 500]),
                ),
            )
            samples += [np.frombuffer(r[0], dtype="<f8") for r in rows]
        rows_ok = [s.reshape(-1, d) for s in samples if d and s.size % d == 0]
        sample = np.concatenate(rows_ok) if rows_ok else np.empty((0, d))
        out[pool.dataset] = normalisation(stats[chosen], sample)
    return out

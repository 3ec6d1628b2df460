"""Per-dataset normalisation statistics of the episodes a manifest chose.

Exact mean, std, min and max per action dimension come from the chosen episodes' stored moments
(each episode counted once, however often it repeats); q01 and q99 come from the action
samples of at most 2,000 of them. The per-episode sums are read once per cached pool.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.datasets.compare import normalisation
from service.datasets.statistics import stack_samples
from service.db.models import EpisodeVector
from service.db.rows import fetch_tuples
from service.mixing import manifest
from service.mixing.manifest import Plan, Pool
from service.scoring import moments

QUANTILE_EPISODES = 2000


def _moment_rows(session: Session, dataset: str) -> list[tuple[Any, bytes]]:
    """(episode id, encoded moments) of the dataset; legacy `action_stats` converted."""
    rows = fetch_tuples(
        session,
        select(EpisodeVector.episode_id, EpisodeVector.name, EpisodeVector.data).where(
            EpisodeVector.dataset == dataset,
            EpisodeVector.name.in_((moments.NAME, moments.LEGACY_NAME)),
        ),
    )
    out = []
    for eid, name, data in rows:
        if name == moments.LEGACY_NAME:
            legacy = np.frombuffer(data, dtype="<f8")
            data = np.asarray(moments.DimMoments.from_legacy(legacy).encode(), "<f8").tobytes()
        out.append((eid, data))
    return out


def _stats_of(session: Session, pool: Pool) -> np.ndarray | None:
    """(len(pool), 5d) encoded moments aligned to the pool, or None when widths differ or an
    episode has none."""
    cached = getattr(pool, "_stats", None)
    if cached is not None:
        return cached if cached.size else None
    pool._stats = np.empty(0)  # type: ignore[attr-defined]
    rows = _moment_rows(session, pool.dataset)
    ids = np.array([r[0] for r in rows], dtype="S32")
    pos = np.searchsorted(pool.ids, ids)
    ok = pos < len(pool)
    ok[ok] = pool.ids[pos[ok]] == ids[ok]
    # Only the pool's widths count: an episode left out of it (another robot's, flagged
    # dimension_mismatch) must not take the statistics from the rest.
    mine = [r[1] for r, keep in zip(rows, ok.tolist(), strict=True) if keep]
    if len(mine) != len(pool) or len({len(m) for m in mine}) != 1:
        return None
    width = len(mine[0]) // 8
    found = np.frombuffer(b"".join(mine), dtype="<f8").reshape(len(mine), width)
    stats = np.empty((len(pool), width))
    stats[pos[ok]] = found
    pool._stats = stats  # type: ignore[attr-defined]
    return stats


def for_plan(
    session: Session, pl: Plan, pools: list[Pool], names: dict[str, list[str]] | None = None
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for i, chosen in manifest.chosen(pl, pools).items():
        pool = pools[i]
        stats = _stats_of(session, pool)
        if stats is None:
            out[pool.dataset] = {
                "episodes": int(chosen.size),
                "dims": 0,
                "per_dim": [],
                "note": "action widths differ or statistics are missing",
            }
            continue
        d = stats.shape[1] // 5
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
        sample = stack_samples(samples, d)
        out[pool.dataset] = normalisation(
            stats[chosen], sample, (names or {}).get(pool.dataset, [])
        )
    return out

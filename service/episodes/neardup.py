"""Near-duplicate episodes: index an episode's trajectory signature by its four bands, find
the earlier episodes that share one, and keep those whose signatures are close.

Candidates come from four indexed equality lookups (`ix_signature_bands_band_key`), so the
cost does not grow with the number of episodes beyond the few that collide by chance; each
candidate's full signature is then compared. The later episode of a pair is the one flagged
`near_duplicate`, naming its twin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sqlalchemy import delete, insert, or_, select
from sqlalchemy.orm import Session

from service.db.models import EpisodeFlag, EpisodeSignatureBand, EpisodeVector
from service.scoring.registry import ScoreResult
from service.scoring.signature import NAME, hamming, join

# Of 64 bits: a replay with sensor noise or a re-export differs in 0-2; another demonstration
# in ~20-32, and even near-identical scripted motions (sinusoids of close frequencies) in 6+.
MAX_TRAJECTORY_BITS = 3
MAX_FRAME_BITS = 12  # of 64, when both episodes have a camera
MAX_CANDIDATES = 200
MAX_LENGTH_RATIO = 1.1  # a replay or a copy has (nearly) the same number of steps


@dataclass(frozen=True)
class Twin:
    episode_id: str
    trajectory_bits: int
    frame_bits: int | None


def _signature(parts: list[float]) -> tuple[int | None, int | None]:
    return join(parts[:4]), join(parts[4:8]) if len(parts) >= 8 else None


def index_and_find(session: Session, episode_id: str, parts: list[float] | None) -> list[Twin]:
    """Replace the episode's bands and return its earlier near-duplicates, closest first."""
    session.execute(
        delete(EpisodeSignatureBand).where(EpisodeSignatureBand.episode_id == episode_id)
    )
    if not parts:
        return []
    if _signature(parts)[0] is None:
        return []
    keys = [int(p) for p in parts[:4]]
    session.execute(
        insert(EpisodeSignatureBand),
        [{"episode_id": episode_id, "band": b, "key": k} for b, k in enumerate(keys)],
    )
    candidates = list(
        session.scalars(
            select(EpisodeSignatureBand.episode_id)
            .where(
                or_(
                    *[
                        (EpisodeSignatureBand.band == b) & (EpisodeSignatureBand.key == k)
                        for b, k in enumerate(keys)
                    ]
                ),
                EpisodeSignatureBand.episode_id < episode_id,  # ids grow with upload time
            )
            .distinct()
            .limit(MAX_CANDIDATES)
        )
    )
    if not candidates:
        return []
    rows = session.execute(
        select(EpisodeVector.episode_id, EpisodeVector.data).where(
            EpisodeVector.episode_id.in_(candidates), EpisodeVector.name == NAME
        )
    ).all()
    twins = []
    for other, data in rows:
        c = close(parts, np.frombuffer(data, dtype="<f8").tolist())
        if c is not None:
            twins.append(Twin(other, c[0], c[1]))
    return sorted(twins, key=lambda t: (t.trajectory_bits, t.frame_bits or 0, t.episode_id))


def flag_twins(session: Session, episode_id: str, version: str, result: ScoreResult) -> list[str]:
    """Index the episode's signature (from the `signature` scorer's result) and flag it
    `near_duplicate` when an earlier episode is close; returns the reasons it added."""
    twins = index_and_find(session, episode_id, result.vectors.get(NAME))
    if not twins:
        return []
    best = twins[0]
    frames = f", frames within {best.frame_bits} bits" if best.frame_bits is not None else ""
    more = f" (and {len(twins) - 1} more)" if len(twins) > 1 else ""
    session.execute(
        insert(EpisodeFlag).values(
            episode_id=episode_id,
            reason="near_duplicate",
            value=float(best.trajectory_bits),
            threshold=float(MAX_TRAJECTORY_BITS),
            detail=f"twin {best.episode_id}: trajectory within {best.trajectory_bits} of 64 "
            f"bits{frames}{more}",
            scorer="signature",  # replaced with the scorer's other rows on a rescore
            scorer_version=version,
        )
    )
    return ["near_duplicate"]


@dataclass(frozen=True)
class Pair:
    a: str
    b: str
    trajectory_bits: int
    frame_bits: int | None


def _bands_of(session: Session, ids: list[str]) -> dict[tuple[int, int], list[str]]:
    out: dict[tuple[int, int], list[str]] = {}
    for lo in range(0, len(ids), 500):
        rows = session.execute(
            select(
                EpisodeSignatureBand.episode_id, EpisodeSignatureBand.band, EpisodeSignatureBand.key
            ).where(EpisodeSignatureBand.episode_id.in_(ids[lo : lo + 500]))
        )
        for eid, band, key in rows:
            out.setdefault((band, key), []).append(eid)
    return out


def _signatures(session: Session, ids: set[str]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    wanted = sorted(ids)
    for lo in range(0, len(wanted), 500):
        rows = session.execute(
            select(EpisodeVector.episode_id, EpisodeVector.data).where(
                EpisodeVector.episode_id.in_(wanted[lo : lo + 500]), EpisodeVector.name == NAME
            )
        )
        for eid, data in rows:
            out[eid] = np.frombuffer(data, dtype="<f8").tolist()
    return out


def close(p: list[float], q: list[float]) -> tuple[int, int | None] | None:
    """(trajectory bits, frame bits) when two signatures are twins, else None."""
    pt, pf = _signature(p)
    qt, qf = _signature(q)
    if pt is None or qt is None:
        return None
    steps, o_steps = (p[8] if len(p) > 8 else 0.0), (q[8] if len(q) > 8 else 0.0)
    if min(steps, o_steps) <= 0 or max(steps, o_steps) > MAX_LENGTH_RATIO * min(steps, o_steps):
        return None
    t_bits = hamming(pt, qt)
    if t_bits > MAX_TRAJECTORY_BITS:
        return None
    f_bits = hamming(pf, qf) if pf is not None and qf is not None else None
    if f_bits is not None and f_bits > MAX_FRAME_BITS:
        return None
    return t_bits, f_bits


def cross_pairs(session: Session, a_ids: list[str], b_ids: list[str]) -> list[Pair]:
    """Near-duplicate pairs with one episode in each list (the same episode excluded): two
    band reads and the candidates' signatures, linear in the lists' sizes."""
    a_bands, b_bands = _bands_of(session, a_ids), _bands_of(session, b_ids)
    candidates = {
        (x, y) for key, xs in a_bands.items() for x in xs for y in b_bands.get(key, []) if x != y
    }
    sigs = _signatures(session, {e for pair in candidates for e in pair})
    out = []
    for x, y in sorted(candidates):
        if x in sigs and y in sigs and (c := close(sigs[x], sigs[y])) is not None:
            out.append(Pair(x, y, c[0], c[1]))
    return out

"""Near-duplicate episodes: one signature row per episode (its trajectory hash as four indexed
16-bit bands, its frame hash, its step count), the earlier episodes sharing a band as
candidates, and those whose signatures are close as twins.

Candidates come from one query over four single-column indexes (`t0 = ? OR t1 = ? OR ...`),
so the cost does not grow with the number of episodes beyond the few that collide by chance.
The later episode of a pair (by id, that is upload order) is the one flagged `near_duplicate`,
naming its twin, whichever of the two is scored first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import Executable, bindparam, delete, insert, or_, select
from sqlalchemy.orm import Session

from service.db import locks
from service.db.models import Episode, EpisodeFlag, EpisodeSignature
from service.scoring.registry import ScoreResult
from service.scoring.signature import NAME, hamming, join

# Of 64 bits: a replay with sensor noise or a re-export differs in 0-2; another demonstration
# in ~20-32, and even near-identical scripted motions (sinusoids of close frequencies) in 6+.
MAX_TRAJECTORY_BITS = 3
MAX_FRAME_BITS = 12  # of 64, when both episodes have a camera
MAX_LENGTH_RATIO = 1.1  # a replay or a copy has (nearly) the same number of steps
# How far apart two twins' levels (each action dimension's mean and spread) may be, as a share
# of the dimension's spread: a replay's noise moves them by far less; reaches to targets a few
# centimetres apart, which the standardised hash cannot tell apart, by far more.
MAX_LEVEL_SHIFT = 0.25
MAX_CANDIDATES = 200
BATCH = 500


@dataclass(frozen=True)
class Sig:
    episode_id: str
    trajectory: int
    frame: int | None
    steps: int
    bands: tuple[int, int, int, int]
    # Means, then spreads; None: stored before levels were (the hash alone decides).
    levels: npt.NDArray[np.float64] | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Pair:
    a: str
    b: str
    trajectory_bits: int
    frame_bits: int | None


def _of_row(r: Any) -> Sig:
    """An EpisodeSignature, or a row with its columns."""
    bands = (r.t0, r.t1, r.t2, r.t3)
    frame_parts = [r.f0, r.f1, r.f2, r.f3]
    frame = None if None in frame_parts else join([float(x or 0) for x in frame_parts])
    trajectory = join([float(b) for b in bands])
    assert trajectory is not None
    raw = getattr(r, "levels", None)
    levels = np.frombuffer(raw, dtype="<f8") if raw else None
    return Sig(r.episode_id, trajectory, frame, r.steps, bands, levels)


def same_levels(p: npt.NDArray[np.float64], q: npt.NDArray[np.float64]) -> bool:
    """Whether two episodes' action levels agree within MAX_LEVEL_SHIFT of each dimension's
    spread (a dimension held still in both: of its magnitude, so sensor noise is no shift)."""
    if p.size != q.size or p.size % 2:
        return False
    d = p.size // 2
    mean_p, mean_q, spread_p, spread_q = p[:d], q[:d], p[d:], q[d:]
    floor = 1e-3 * np.maximum(np.abs(mean_p), np.abs(mean_q)) + 1e-9
    scale = np.maximum(np.maximum(spread_p, spread_q), floor)
    shift = np.maximum(np.abs(mean_p - mean_q), np.abs(spread_p - spread_q))
    return bool((shift <= MAX_LEVEL_SHIFT * scale).all())


def close(p: Sig, q: Sig) -> tuple[int, int | None] | None:
    """(trajectory bits, frame bits) when two signatures are twins, else None."""
    if min(p.steps, q.steps) <= 0 or max(p.steps, q.steps) > MAX_LENGTH_RATIO * min(
        p.steps, q.steps
    ):
        return None
    t_bits = hamming(p.trajectory, q.trajectory)
    if t_bits > MAX_TRAJECTORY_BITS:
        return None
    if p.levels is not None and q.levels is not None and not same_levels(p.levels, q.levels):
        return None
    f_bits = hamming(p.frame, q.frame) if p.frame is not None and q.frame is not None else None
    if f_bits is not None and f_bits > MAX_FRAME_BITS:
        return None
    return t_bits, f_bits


def _sharing(bands: Sequence[Any]) -> Any:
    c = EpisodeSignature
    return or_(c.t0 == bands[0], c.t1 == bands[1], c.t2 == bands[2], c.t3 == bands[3])


@cache
def _candidates() -> Executable:
    """Other episodes sharing a band with `b_t0`..`b_t3`: built once, it runs per episode."""
    c = EpisodeSignature
    return (
        select(*c.__table__.columns)
        .where(
            _sharing([bindparam(f"b_t{i}") for i in range(4)]),
            c.episode_id != bindparam("b_id"),
        )
        .limit(MAX_CANDIDATES)
    )


@dataclass
class Twins:
    """What storing a batch's signatures found: the batch's episodes flagged (the later of a
    pair), and for episodes stored before with an earlier twin in the batch, that twin."""

    flagged: set[str]
    # An episode stored before -> its closest earlier twin in the batch, and that one's
    # scorer version.
    later: dict[str, tuple[Pair, str]]


def store_signatures(
    session: Session, items: Sequence[tuple[str, str, ScoreResult, bool]]
) -> Twins:
    """Store each (episode id, scorer version, `signature` result, first scoring) episode's
    signature and flag it `near_duplicate` when an earlier episode is close.

    The later episode (by id: upload order) of a pair is the one flagged, whichever is scored
    first: a batch's signatures are all inserted before any is compared, so twins in one batch
    find each other; an episode that finds a twin stored before it but uploaded after comes
    back in `later`, for `flag_later`. On PostgreSQL the bands' locks make twins scored at once
    by two workers take turns (service/db/locks.py). `first`: never scored, so there is no
    earlier row to replace."""
    stale = [episode_id for episode_id, _, _, first in items if not first]
    if stale:
        session.execute(delete(EpisodeSignature).where(EpisodeSignature.episode_id.in_(stale)))
    rows: list[dict[str, object]] = []
    versions: list[str] = []
    for episode_id, version, result, _ in items:
        parts = result.vectors.get(NAME)
        if not parts or parts[0] < 0:
            continue
        frame = [int(x) if x >= 0 else None for x in parts[4:8]]
        row: dict[str, object] = {"episode_id": episode_id, "steps": int(parts[8])}
        row["levels"] = np.asarray(parts[9:], dtype="<f8").tobytes() if len(parts) > 9 else None
        row.update({f"t{i}": int(parts[i]) for i in range(4)})
        row.update({f"f{i}": frame[i] for i in range(4)})
        rows.append(row)
        versions.append(version)
    found = Twins(set(), {})
    if not rows:
        return found
    sigs = [_of_row(SimpleNamespace(**row)) for row in rows]
    locks.signature_bands(session, [(k, b) for sig in sigs for k, b in enumerate(sig.bands)])
    # Core statements on the connection: this runs once per scored episode.
    conn = session.connection()
    conn.execute(insert(EpisodeSignature), rows)
    flags = []
    for me, version in zip(sigs, versions, strict=True):
        near = conn.execute(
            _candidates(), {"b_id": me.episode_id, **{f"b_t{i}": me.bands[i] for i in range(4)}}
        )
        earlier = []
        for other in near:
            c = close(me, _of_row(other))
            if c is None:
                continue
            pair = Pair(me.episode_id, other.episode_id, c[0], c[1])
            if other.episode_id < me.episode_id:
                earlier.append(pair)
            else:  # `other` is the later one: it names its closest earlier twin
                mine = Pair(other.episode_id, me.episode_id, c[0], c[1])
                known = found.later.get(other.episode_id)
                if known is None or _rank(mine) < _rank(known[0]):
                    found.later[other.episode_id] = (mine, version)
        if earlier:
            flags.append(_flag(min(earlier, key=_rank), len(earlier) - 1, version))
            found.flagged.add(me.episode_id)
    if flags:
        session.execute(insert(EpisodeFlag), flags)
    for episode_id in found.flagged:
        found.later.pop(episode_id, None)  # flagged already, naming a twin of its own batch
    return found


def flag_later(session: Session, later: dict[str, tuple[Pair, str]]) -> list[str]:
    """Flag the episodes stored before that an earlier twin of theirs has just joined (from
    `store_signatures`), unless they carry the flag already; returns the ones flagged. Call
    it after the transaction's bump, and stamp what it returns: the rows are other episodes'
    (the counter first, then episode rows, as every writer orders them)."""
    if not later:
        return []
    have = set(
        session.scalars(
            select(EpisodeFlag.episode_id).where(
                EpisodeFlag.episode_id.in_(list(later)), EpisodeFlag.reason == "near_duplicate"
            )
        )
    )
    alive = set(session.scalars(select(Episode.id).where(Episode.id.in_(list(later)))))
    todo = sorted(e for e in later if e not in have and e in alive)
    if todo:
        session.execute(insert(EpisodeFlag), [_flag(later[e][0], 0, later[e][1]) for e in todo])
    return todo


def _rank(pair: Pair) -> tuple[int, int, str]:
    return (pair.trajectory_bits, pair.frame_bits or 0, pair.b)


def _flag(best: Pair, more: int, version: str) -> dict[str, object]:
    frames = f", frames within {best.frame_bits} bits" if best.frame_bits is not None else ""
    also = f" (and {more} more)" if more else ""
    return {
        "episode_id": best.a,
        "reason": "near_duplicate",
        "value": float(best.trajectory_bits),
        "threshold": float(MAX_TRAJECTORY_BITS),
        "detail": f"twin {best.b}: trajectory within {best.trajectory_bits} of 64 bits"
        f"{frames}{also}",
        "scorer": "signature",  # replaced with the scorer's other rows on a rescore
        "scorer_version": version,
    }


def _signatures(session: Session, ids: list[str]) -> list[Sig]:
    out = []
    for lo in range(0, len(ids), BATCH):
        rows = session.scalars(
            select(EpisodeSignature).where(EpisodeSignature.episode_id.in_(ids[lo : lo + BATCH]))
        )
        out += [_of_row(r) for r in rows]
    return out


def cross_pairs(session: Session, a_ids: list[str], b_ids: list[str]) -> list[Pair]:
    """Near-duplicate pairs with one episode in each list (the same episode excluded): both
    lists' signatures read once, candidates by shared bands, linear in the lists' sizes."""
    b_sigs = _signatures(session, b_ids)
    by_band: dict[tuple[int, int], list[Sig]] = {}
    for s in b_sigs:
        for k, v in enumerate(s.bands):
            by_band.setdefault((k, v), []).append(s)
    out = []
    for s in _signatures(session, a_ids):
        seen: set[str] = set()
        for k, v in enumerate(s.bands):
            for o in by_band.get((k, v), []):
                if o.episode_id == s.episode_id or o.episode_id in seen:
                    continue
                seen.add(o.episode_id)
                c = close(s, o)
                if c is not None:
                    out.append(Pair(s.episode_id, o.episode_id, c[0], c[1]))
    return sorted(out, key=lambda p: (p.a, p.b))

"""Near-duplicate episodes: one signature row per episode (its trajectory hash as four indexed
16-bit bands, its frame hash, its step count), the earlier episodes sharing a band as
candidates, and those whose signatures are close as twins.

Candidates come from one query over four single-column indexes (`t0 = ? OR t1 = ? OR ...`),
so the cost does not grow with the number of episodes beyond the few that collide by chance.
The later episode of a pair is the one flagged `near_duplicate`, naming its twin.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from types import SimpleNamespace
from typing import Any

from sqlalchemy import Executable, bindparam, delete, insert, or_, select
from sqlalchemy.orm import Session

from service.db.models import EpisodeFlag, EpisodeSignature
from service.scoring.registry import ScoreResult
from service.scoring.signature import NAME, hamming, join

# Of 64 bits: a replay with sensor noise or a re-export differs in 0-2; another demonstration
# in ~20-32, and even near-identical scripted motions (sinusoids of close frequencies) in 6+.
MAX_TRAJECTORY_BITS = 3
MAX_FRAME_BITS = 12  # of 64, when both episodes have a camera
MAX_LENGTH_RATIO = 1.1  # a replay or a copy has (nearly) the same number of steps
MAX_CANDIDATES = 200
BATCH = 500


@dataclass(frozen=True)
class Sig:
    episode_id: str
    trajectory: int
    frame: int | None
    steps: int
    bands: tuple[int, int, int, int]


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
    return Sig(r.episode_id, trajectory, frame, r.steps, bands)


def close(p: Sig, q: Sig) -> tuple[int, int | None] | None:
    """(trajectory bits, frame bits) when two signatures are twins, else None."""
    if min(p.steps, q.steps) <= 0 or max(p.steps, q.steps) > MAX_LENGTH_RATIO * min(
        p.steps, q.steps
    ):
        return None
    t_bits = hamming(p.trajectory, q.trajectory)
    if t_bits > MAX_TRAJECTORY_BITS:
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
    """Earlier episodes sharing a band with `b_t0`..`b_t3`: built once, it runs per episode."""
    c = EpisodeSignature
    return (
        select(*c.__table__.columns)
        .where(
            _sharing([bindparam(f"b_t{i}") for i in range(4)]),
            c.episode_id < bindparam("b_id"),
        )
        .limit(MAX_CANDIDATES)
    )


def flag_twins(
    session: Session, episode_id: str, version: str, result: ScoreResult, *, first: bool = False
) -> list[str]:
    """Store the episode's signature (the `signature` scorer's result) and flag it
    `near_duplicate` when an earlier episode is close; returns the reasons it added. `first`:
    the episode was never scored, so there is no earlier row to replace (one statement less
    on the ingest path)."""
    if not first:
        session.execute(delete(EpisodeSignature).where(EpisodeSignature.episode_id == episode_id))
    parts = result.vectors.get(NAME)
    if not parts or parts[0] < 0:
        return []
    bands = tuple(int(x) for x in parts[:4])
    frame = [int(x) if x >= 0 else None for x in parts[4:8]]
    row: dict[str, object] = {"episode_id": episode_id, "steps": int(parts[8])}
    row.update({f"t{i}": bands[i] for i in range(4)})
    row.update({f"f{i}": frame[i] for i in range(4)})
    # Core statements on the connection: this runs once per scored episode.
    conn = session.connection()
    conn.execute(insert(EpisodeSignature), [row])
    me = _of_row(SimpleNamespace(**row))
    earlier = conn.execute(
        _candidates(), {"b_id": episode_id, **{f"b_t{i}": bands[i] for i in range(4)}}
    )
    twins = []
    for other in earlier:
        c = close(me, _of_row(other))
        if c is not None:
            twins.append(Pair(episode_id, other.episode_id, c[0], c[1]))
    if not twins:
        return []
    best = min(twins, key=lambda t: (t.trajectory_bits, t.frame_bits or 0, t.b))
    frames = f", frames within {best.frame_bits} bits" if best.frame_bits is not None else ""
    more = f" (and {len(twins) - 1} more)" if len(twins) > 1 else ""
    session.execute(
        insert(EpisodeFlag).values(
            episode_id=episode_id,
            reason="near_duplicate",
            value=float(best.trajectory_bits),
            threshold=float(MAX_TRAJECTORY_BITS),
            detail=f"twin {best.b}: trajectory within {best.trajectory_bits} of 64 bits"
            f"{frames}{more}",
            scorer="signature",  # replaced with the scorer's other rows on a rescore
            scorer_version=version,
        )
    )
    return ["near_duplicate"]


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

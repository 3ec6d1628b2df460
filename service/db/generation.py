"""The eligibility generation: one counter every writer that can change a mix's input bumps.

Uploads, claims, finished or failed jobs, policy and mapping changes (and, later, reviews) bump
it in their own transaction; readers compare it with the generation their cache was built at.
"""

from __future__ import annotations

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.db.models import Counter

ELIGIBILITY = "eligibility"


def bump(session: Session, name: str = ELIGIBILITY) -> None:
    result = session.execute(
        update(Counter).where(Counter.name == name).values(value=Counter.value + 1)
    )
    if not result.rowcount:  # type: ignore[attr-defined]
        session.add(Counter(name=name, value=1))
        session.flush()


def current(session: Session, name: str = ELIGIBILITY) -> int:
    return int(session.scalar(select(Counter.value).where(Counter.name == name)) or 0)

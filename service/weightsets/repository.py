"""Weight-set rows: add a version, read the latest or a given one, list. Nothing commits."""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db.models import WeightSet


def latest_version(session: Session, name: str) -> int:
    return int(
        session.scalar(select(func.max(WeightSet.version)).where(WeightSet.name == name)) or 0
    )


def add(
    session: Session,
    name: str,
    group_by: str,
    weights: dict[str, float],
    *,
    source: str,
    notes: str,
    created_by: str,
    provenance: dict[str, Any] | None = None,
) -> WeightSet:
    row = WeightSet(
        name=name,
        version=latest_version(session, name) + 1,
        group_by=group_by,
        weights=weights,
        source=source,
        notes=notes,
        provenance=provenance,
        created_by=created_by,
    )
    session.add(row)
    session.flush()
    return row


def get(session: Session, name: str, version: int | None = None) -> WeightSet | None:
    q = select(WeightSet).where(WeightSet.name == name)
    if version is not None:
        return session.scalar(q.where(WeightSet.version == version))
    return session.scalar(q.order_by(WeightSet.version.desc()).limit(1))


def versions(session: Session, name: str) -> list[WeightSet]:
    return list(
        session.scalars(select(WeightSet).where(WeightSet.name == name).order_by(WeightSet.version))
    )


def latest_all(session: Session) -> list[WeightSet]:
    newest = (
        select(WeightSet.name, func.max(WeightSet.version).label("v"))
        .group_by(WeightSet.name)
        .subquery()
    )
    return list(
        session.scalars(
            select(WeightSet)
            .join(newest, (WeightSet.name == newest.c.name) & (WeightSet.version == newest.c.v))
            .order_by(WeightSet.name)
        )
    )

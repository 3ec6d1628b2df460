"""Dataset topic mappings: stored rows, with the convention's defaults when none is stored."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.db import generation
from service.db.models import DatasetConfig, Episode
from service.db.types import utcnow
from service.mcapio.decode import TopicMapping
from service.scoring.policy import Policy

DEFAULT_ACTION_TOPIC = "/action"
DEFAULT_OBSERVATION_TOPIC = "/observation/state"


def get_config(session: Session, name: str) -> DatasetConfig:
    row = session.get(DatasetConfig, name)
    if row is None:
        row = DatasetConfig(
            name=name,
            action_topic=DEFAULT_ACTION_TOPIC,
            action_field=None,
            observation_topic=DEFAULT_OBSERVATION_TOPIC,
            observation_field=None,
            policy={},
            policy_version=1,
        )
    return row


def put_config(
    session: Session,
    name: str,
    *,
    action_topic: str,
    action_field: str | None,
    observation_topic: str,
    observation_field: str | None,
    labels: dict[str, dict[str, str]] | None = None,
    camera_topics: list[str] | None = None,
    names: dict[str, list[str] | None] | None = None,
) -> DatasetConfig:
    """Store the mapping. `names` gives each role's dimension order; a role it leaves out
    (or None) keeps the order pinned so far where its topic and field stay the same, and is
    pinned again by the next scoring where they change."""
    row = session.get(DatasetConfig, name)
    if row is None:
        row = get_config(session, name)
        session.add(row)
    given = names or {}
    for role, topic, fld in (
        ("action", action_topic, action_field),
        ("observation", observation_topic, observation_field),
    ):
        m = mapping_of(row)[role]
        kept = getattr(row, f"{role}_names") if (m.topic, m.field) == (topic, fld) else None
        setattr(row, f"{role}_names", given.get(role) or kept)
    row.action_topic = action_topic
    row.action_field = action_field
    row.observation_topic = observation_topic
    row.observation_field = observation_field
    row.labels = labels
    row.camera_topics = camera_topics
    row.updated_at = utcnow()
    session.flush()
    generation.bump(session)
    return row


def policy_of(cfg: DatasetConfig) -> Policy:
    return Policy.model_validate(cfg.policy or {})


def put_policy(session: Session, name: str, policy: Policy) -> DatasetConfig:
    """Store a new policy and bump its version, so new outputs say which rules made them."""
    row = session.get(DatasetConfig, name)
    if row is None:
        row = get_config(session, name)
        session.add(row)
    row.policy = policy.model_dump(mode="json")
    row.policy_version = (row.policy_version or 1) + 1
    row.updated_at = utcnow()
    session.flush()
    generation.bump(session)
    return row


def mapping_for(session: Session, dataset: str) -> dict[str, TopicMapping]:
    return mapping_of(get_config(session, dataset))


def mapping_of(cfg: DatasetConfig) -> dict[str, TopicMapping]:
    return {
        "action": TopicMapping(cfg.action_topic, cfg.action_field, _names(cfg.action_names)),
        "observation": TopicMapping(
            cfg.observation_topic, cfg.observation_field, _names(cfg.observation_names)
        ),
    }


def _names(stored: object) -> tuple[str, ...] | None:
    return tuple(str(n) for n in stored) if isinstance(stored, list) and stored else None


def pin_names(
    session: Session, dataset: str, role: str, mapping: TopicMapping, names: list[str]
) -> tuple[str, ...] | None:
    """The role's dimension order, pinned to `names` unless one is pinned already (by another
    worker, a moment ago) or the mapping changed since the job read it (None: the job's
    result is stale anyway, and a rescore follows). Locks the config row, so two workers
    scoring a new dataset's first episodes agree on one order."""
    row = session.get(DatasetConfig, dataset, with_for_update=True)
    if row is None:
        row = get_config(session, dataset)
        session.add(row)
    current = mapping_of(row)[role]
    if (current.topic, current.field) != (mapping.topic, mapping.field):
        return None
    if current.names is None:
        setattr(row, f"{role}_names", list(names))
        session.flush()
        return tuple(names)
    return current.names


def has_episodes(session: Session, name: str) -> bool:
    return session.scalar(select(Episode.id).where(Episode.dataset == name).limit(1)) is not None


def status_counts(session: Session) -> dict[str, dict[str, int]]:
    """Episodes per dataset and status."""
    rows = session.execute(
        select(Episode.dataset, Episode.status, func.count()).group_by(
            Episode.dataset, Episode.status
        )
    ).all()
    by: dict[str, dict[str, int]] = {}
    for name, status, n in rows:
        by.setdefault(name, {})[status] = int(n)
    return by


def stored_config(session: Session, name: str) -> DatasetConfig | None:
    """The dataset's config row, or None where only the convention's defaults apply."""
    return session.get(DatasetConfig, name)


def recent_files(session: Session, name: str, k: int) -> list[tuple[str, str]]:
    """(episode id, sha256) of the dataset's k most recent uploads."""
    rows = session.execute(
        select(Episode.id, Episode.sha256)
        .where(Episode.dataset == name)
        .order_by(Episode.id.desc())
        .limit(k)
    ).all()
    return [(eid, sha) for eid, sha in rows]

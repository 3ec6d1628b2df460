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
    mapping: dict[str, TopicMapping],
    *,
    labels: dict[str, dict[str, str]] | None = None,
    camera_topics: list[str] | None = None,
) -> DatasetConfig:
    """Store the mapping. A role whose `names` is None keeps the dimension order pinned so
    far where it reads the same topics and fields, and is pinned again by the next scoring
    where they change."""
    row = session.get(DatasetConfig, name)
    if row is None:
        row = get_config(session, name)
        session.add(row)
    stored = mapping_of(row)
    for role, m in mapping.items():
        kept = stored[role].names if stored[role].same_source(m) else None
        names = m.names or kept
        setattr(row, f"{role}_topic", m.topic)
        setattr(row, f"{role}_field", m.field)
        setattr(row, f"{role}_names", list(names) if names else None)
        joined = [{"topic": j.topic, "field": j.field, "fill": j.fill} for j in m.join]
        setattr(row, f"{role}_join", joined or None)
        setattr(row, f"{role}_drop", list(m.drop) or None)
        setattr(row, f"{role}_clock", m.clock)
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
    def role(r: str) -> TopicMapping:
        return TopicMapping(
            getattr(cfg, f"{r}_topic"),
            getattr(cfg, f"{r}_field"),
            _names(getattr(cfg, f"{r}_names")),
            _joined(getattr(cfg, f"{r}_join")),
            drop=_names(getattr(cfg, f"{r}_drop")) or (),
            clock=getattr(cfg, f"{r}_clock") or None,
        )

    return {"action": role("action"), "observation": role("observation")}


def _names(stored: object) -> tuple[str, ...] | None:
    return tuple(str(n) for n in stored) if isinstance(stored, list) and stored else None


def _joined(stored: object) -> tuple[TopicMapping, ...]:
    if not isinstance(stored, list):
        return ()
    return tuple(
        TopicMapping(str(j["topic"]), j.get("field") or None, fill=j.get("fill") or None)
        for j in stored
        if isinstance(j, dict) and j.get("topic")
    )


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
    if not current.same_source(mapping):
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

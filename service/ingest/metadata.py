"""Episode metadata: the MCAP `episode` record merged with query-parameter overrides."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from service.errors import Unprocessable

KNOWN = ("dataset", "task", "embodiment", "success", "robot_id", "operator")
_TRUE = {"true", "1", "yes", "y", "t"}
_FALSE = {"false", "0", "no", "n", "f"}
_MAX_NAME = 200


@dataclass(frozen=True)
class EpisodeMeta:
    dataset: str
    task: str = ""
    embodiment: str = ""
    success: bool | None = None
    robot_id: str = ""
    operator: str | None = None
    extra: dict[str, str] = field(default_factory=dict)


def parse_success(value: str | None) -> bool | None:
    """Missing or empty success is *unknown*, never assumed true."""
    if value is None or value.strip() == "":
        return None
    v = value.strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise Unprocessable(f"success must be true or false, got {value!r}")


def merge(from_file: Mapping[str, str] | None, overrides: Mapping[str, str | None]) -> EpisodeMeta:
    values = dict(from_file or {})
    values.update({k: v for k, v in overrides.items() if v is not None})
    dataset = (values.get("dataset") or "").strip()
    if not dataset:
        raise Unprocessable(
            "dataset is required: put it in the MCAP 'episode' Metadata record or pass "
            "?dataset=... (see docs/mcap-convention.md)"
        )
    for name in ("dataset", "embodiment", "robot_id", "operator"):
        if len(values.get(name) or "") > _MAX_NAME:
            raise Unprocessable(f"{name} is longer than {_MAX_NAME} characters")
    return EpisodeMeta(
        dataset=dataset,
        task=values.get("task", ""),
        embodiment=values.get("embodiment", ""),
        success=parse_success(values.get("success")),
        robot_id=values.get("robot_id", ""),
        operator=values.get("operator") or None,
        extra={k: v for k, v in values.items() if k not in KNOWN},
    )

"""The scorer registry. Built-ins are listed here; labs add their own through the Python entry
point group `winnow.scorers` (each entry point names a `Scorer` object) or WINNOW_SCORERS.

A scorer is a pure function of the decoded episode and its context (metadata and the dataset's
policy) returning metrics, flags and vectors. Its version is stored with every output, so a
change of code or policy shows which rules produced what.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import import_module
from importlib.metadata import entry_points

from service.mcapio.decode import DecodedEpisode
from service.scoring.policy import Policy

ENTRY_POINT_GROUP = "winnow.scorers"

Metrics = Mapping[str, float | None]


@dataclass(frozen=True)
class Flag:
    reason: str
    value: float | None
    threshold: float | None
    detail: str = ""


@dataclass(frozen=True)
class Context:
    episode_id: str
    task: str
    success: bool | None
    policy: Policy
    # The dataset maps its own observation topic (not the convention's default): an episode
    # without messages there is flagged, where a dataset that logs no state is not.
    observation_required: bool = False
    # Per camera topic, the dataset's median sharpness (service/episodes/references.py): a
    # whole episode far below it is out of focus.
    camera_sharpness: Mapping[str, float] = field(default_factory=dict)


@dataclass
class ScoreResult:
    metrics: dict[str, float | None] = field(default_factory=dict)
    flags: list[Flag] = field(default_factory=list)
    vectors: dict[str, list[float]] = field(default_factory=dict)


@dataclass(frozen=True)
class Scorer:
    name: str
    version: str
    score: Callable[[DecodedEpisode, Context], ScoreResult]


def builtin_scorers() -> list[Scorer]:
    from service.scoring.camera import CAMERA
    from service.scoring.core import CORE
    from service.scoring.signature import SIGNATURE

    return [CORE, CAMERA, SIGNATURE]


def _import(ref: str) -> object:
    module, _, attr = ref.partition(":")
    if not module or not attr:
        raise ValueError(f"scorer reference {ref!r} is not `module:attribute`")
    return getattr(import_module(module), attr)


def load_scorers(extra: str = "") -> list[Scorer]:
    """Built-ins, then entry-point scorers, then `extra` (WINNOW_SCORERS) references."""
    scorers = builtin_scorers()
    found: list[tuple[str, object]] = [
        (f"entry point {ep.name!r}", ep.load()) for ep in entry_points(group=ENTRY_POINT_GROUP)
    ]
    found += [(ref, _import(ref)) for ref in (r.strip() for r in extra.split(",")) if ref]
    seen = {s.name for s in scorers}
    for origin, scorer in found:
        if not isinstance(scorer, Scorer):
            raise TypeError(f"{origin} is not a winnow Scorer")
        if scorer.name in seen:
            raise ValueError(f"two scorers are named {scorer.name!r}")
        seen.add(scorer.name)
        scorers.append(scorer)
    return scorers

"""The scorer registry. Built-ins are listed here; labs add their own through the Python entry
point group `winnow.scorers` (each entry point names a `Scorer` object), without forking.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib.metadata import entry_points

from service.mcapio.decode import DecodedEpisode

ENTRY_POINT_GROUP = "winnow.scorers"

Metrics = Mapping[str, float | None]


@dataclass(frozen=True)
class Scorer:
    name: str
    version: str
    score: Callable[[DecodedEpisode], Metrics]


def builtin_scorers() -> list[Scorer]:
    from service.scoring.basic import BASIC

    return [BASIC]


def load_scorers() -> list[Scorer]:
    scorers = builtin_scorers()
    seen = {s.name for s in scorers}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        scorer = ep.load()
        if not isinstance(scorer, Scorer):
            raise TypeError(f"entry point {ep.name!r} in {ENTRY_POINT_GROUP} is not a Scorer")
        if scorer.name in seen:
            raise ValueError(f"two scorers are named {scorer.name!r}")
        seen.add(scorer.name)
        scorers.append(scorer)
    return scorers

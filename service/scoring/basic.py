"""Length and duration: what the foundation scores. Full quality scoring builds on this."""

from __future__ import annotations

from service.mcapio.decode import DecodedEpisode
from service.scoring.registry import Metrics, Scorer


def _length_and_duration(episode: DecodedEpisode) -> Metrics:
    # The action stream defines the episode's steps; fall back to observations when a
    # dataset logs no actions, and score an empty episode as length 0 rather than failing.
    stream = episode.streams.get("action")
    if stream is None or len(stream) == 0:
        stream = episode.streams.get("observation")
    if stream is None or len(stream) == 0:
        return {"length": 0.0, "duration_s": 0.0}
    t = stream.log_time_ns
    return {"length": float(len(stream)), "duration_s": float(t[-1] - t[0]) / 1e9}


BASIC = Scorer(name="basic", version="1", score=_length_and_duration)

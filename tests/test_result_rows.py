"""ResultRows writes tuples straight to the driver: they must name every column, in order.

A column added to a results table without a place in the tuples would be left to the
database's default, never to the model's Python-side one; this catches it.
"""

from __future__ import annotations

from service.db.models import EpisodeFlag, EpisodeMetric, EpisodeVector
from service.episodes.repository import _COLUMNS, ResultRows
from service.scoring.registry import Flag, ScoreResult


def test_the_tuples_name_every_column_of_each_table() -> None:
    for model in (EpisodeMetric, EpisodeFlag, EpisodeVector):
        assert set(_COLUMNS[model]) == {c.name for c in model.__table__.columns}


def test_rows_follow_the_column_order() -> None:
    rows = ResultRows()
    result = ScoreResult(
        metrics={"jerk": 0.5, "rate_hz": float("inf")},
        flags=[Flag("high_jerk", 0.5, 0.1, "too jerky"), Flag("high_jerk", 0.9, 0.1, "again")],
        vectors={"fingerprint": [1.0, 2.0]},
    )
    rows.add("e1", "ds", "core", "4.p1", result)
    named = [dict(zip(_COLUMNS[EpisodeMetric], r, strict=True)) for r in rows.metrics]
    assert named[0] == {
        "episode_id": "e1",
        "name": "jerk",
        "value": 0.5,
        "scorer": "core",
        "scorer_version": "4.p1",
        "dataset": "ds",
    }
    assert named[1]["value"] is None  # not finite: stored as null
    flags = [dict(zip(_COLUMNS[EpisodeFlag], r, strict=True)) for r in rows.flags]
    assert [(f["reason"], f["detail"]) for f in flags] == [("high_jerk", "too jerky")]
    (vector,) = [dict(zip(_COLUMNS[EpisodeVector], r, strict=True)) for r in rows.vectors]
    assert vector["data"] == b"\x00\x00\x00\x00\x00\x00\xf0?\x00\x00\x00\x00\x00\x00\x00@"

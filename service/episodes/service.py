"""Episode reads: pages with their flags, one episode in detail, its streams for plotting.

Each function opens its read transaction; queries live in the repository, relative flags are
judged by service/episodes/flags.py, and the pure views are built here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from service.datasets.repository import get_config, mapping_of
from service.datasets.statistics import Judge, flag_condition, judgements
from service.db.engine import reading
from service.db.models import Episode
from service.episodes import repository, series
from service.episodes.flags import BUILTIN_REASONS, flags_for_page
from service.episodes.schemas import (
    ActionDimOut,
    EpisodeOut,
    EpisodePage,
    SeriesOut,
    StreamSeriesOut,
)
from service.errors import BadRequest, Unprocessable
from service.mcapio.decode import DecodeError, decode_episode
from service.mcapio.reader import Limits
from service.runtime import Runtime
from service.scoring import moments


def get(rt: Runtime, episode_id: str) -> Episode:
    """The episode, or a 404 naming it."""
    with reading(rt.factory) as s:
        return repository.require(s, episode_id)


def known(rt: Runtime, hashes: list[str]) -> dict[str, str]:
    if not hashes:
        return {}
    with reading(rt.factory) as s:
        return repository.ids_by_sha(s, hashes)


def page(
    rt: Runtime,
    f: repository.EpisodeFilter,
    *,
    reasons: tuple[str, ...],
    flagged: bool | None,
    cursor: str | None,
    limit: int,
    sort: str,
    judge: Judge = judgements,
) -> EpisodePage:
    with reading(rt.factory) as s:
        if reasons:
            unknown = set(reasons) - BUILTIN_REASONS - repository.known_reasons(s)
            if unknown:
                raise Unprocessable(
                    f"unknown flag reason(s) {', '.join(sorted(unknown))}; known: "
                    f"{', '.join(sorted(BUILTIN_REASONS | repository.known_reasons(s)))}"
                )
        if reasons or flagged is not None:
            judged = judge(s, f.dataset or None)
            f = dataclasses.replace(
                f, flags=flag_condition(reasons, judged), flagged=flagged is not False
            )
        try:
            rows = repository.list_page(s, f, after=cursor, limit=limit + 1, sort=sort)
        except ValueError as exc:
            raise BadRequest(str(exc)) from None
        items = [e for e, _v in rows[:limit]]
        ids = [e.id for e in items]
        metrics = repository.metrics_of(s, ids)
        flags = flags_for_page(s, items, repository.flags_of(s, ids), metrics, judge)
        verdicts = repository.verdicts_of(s, ids)
    return EpisodePage(
        items=[EpisodeOut.of(e, metrics[e.id], flags[e.id], verdicts.get(e.id)) for e in items],
        next_cursor=(
            repository.encode_cursor(sort, *rows[limit - 1]) if len(rows) > limit else None
        ),
    )


def one(rt: Runtime, episode_id: str, judge: Judge = judgements) -> EpisodeOut:
    episode = get(rt, episode_id)
    with reading(rt.factory) as s:
        metrics = repository.metrics_of(s, [episode.id])
        stored = repository.flags_of(s, [episode.id])
        flags = flags_for_page(s, [episode], stored, metrics, judge)
        vectors = repository.vectors_of(s, episode.id)
        verdict = repository.verdicts_of(s, [episode.id]).get(episode.id)
    out = EpisodeOut.of(episode, metrics[episode.id], flags[episode.id], verdict)
    return detail(out, vectors)


def detail(out: EpisodeOut, vectors: dict[str, Any]) -> EpisodeOut:
    """Add the per-dimension and position views that only the single-episode read carries."""
    dims = None
    if moments.NAME in vectors:
        dims = moments.DimMoments.decode(vectors[moments.NAME])
    elif moments.LEGACY_NAME in vectors and vectors[moments.LEGACY_NAME].size > 1:
        dims = moments.DimMoments.from_legacy(vectors[moments.LEGACY_NAME])
    if dims is not None:
        util = vectors.get("action_utilisation")
        names = (out.decoding or {}).get("action", {}).get("names") or []
        std = dims.std
        out.actions = [
            ActionDimOut(
                dim=i,
                name=str(names[i]) if i < len(names) else f"[{i}]",
                min=_num(dims.min[i]),
                max=_num(dims.max[i]),
                mean=_num(dims.mean[i]),
                std=_num(std[i]),
                utilisation=_num(util[i]) if util is not None and i < util.size else None,
            )
            for i in range(dims.dims)
        ]
    steps = {
        role: [int(v) for v in vectors[f"{role}_nonfinite_steps"]]
        for role in ("action", "observation")
        if f"{role}_nonfinite_steps" in vectors
    }
    out.nonfinite_steps = steps
    start, end = out.metrics.get("keep_start"), out.metrics.get("keep_end")
    if start is not None and end is not None and start.value is not None and end.value is not None:
        out.keep_range = [start.value, end.value]
    return out


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def streams(rt: Runtime, episode_id: str, points: int) -> SeriesOut:
    """The mapped streams decoded from the stored file, downsampled for plotting."""
    episode = get(rt, episode_id)
    with reading(rt.factory) as s:
        mapping = mapping_of(get_config(s, episode.dataset))
    limits = Limits(rt.settings.max_chunk_bytes, rt.settings.max_record_bytes)
    try:
        with rt.blobs.local_file(episode.sha256) as path:
            decoded = decode_episode(path, mapping, limits)
    except DecodeError as exc:
        raise Unprocessable(f"episode {episode_id} cannot be decoded: {exc}") from None
    out: dict[str, StreamSeriesOut] = {}
    for role, st in decoded.streams.items():
        view = series.series(st.log_time_ns, st.values, points, actions=role == "action")
        fields = dataclasses.asdict(view)
        out[role] = StreamSeriesOut(topic=st.topic, names=list(st.names), **fields)
    return SeriesOut(episode_id=episode.id, streams=out, missing=decoded.missing)


def inspect(rt: Runtime, episode_id: str) -> dict[str, Any]:
    """The stored file's topics, fields, metadata and a suggested config. Stored files passed
    the upload's chunk checks, so the library reads them within the limits."""
    from winnow_client.inspect import inspect as inspect_file

    episode = get(rt, episode_id)
    with rt.blobs.local_file(episode.sha256) as path:
        return inspect_file(path)

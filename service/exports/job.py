"""The export job (queue kind `export`): read the stored manifest, decode each listed episode
from its stored MCAP through the one adapter, write the dataset with winnow_client.export,
pack it as a reproducible tar and publish that in the blob store."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from winnow_client.export import Camera, Options, SourceEpisode, write
from winnow_client.export.archive import pack
from winnow_client.export.source import camera_key
from winnow_client.export.writer import Planned

from service.datasets.repository import get_config, mapping_of
from service.db.engine import reading, transaction
from service.db.models import Episode, EpisodeFlag, EpisodeMetric, Export
from service.episodes.repository import verdicts_of
from service.exports import repository
from service.mcapio.decode import DecodeError, decode_episode
from service.mcapio.images import read_cameras
from service.mcapio.reader import Limits
from service.mixing import repository as mixes
from service.storage.blobs import BlobStore

KIND = "export"
WRITER_VERSION = 1  # part of an export's id: a writer that writes other bytes is another export
LABEL_KEYS = ("robot_id", "operator", "dataset", "task", "embodiment")
PROGRESS_EVERY_S = 1.0
BATCH = 500  # episode ids per query


def _manifest(session: Session, mix_id: str) -> dict[str, Any]:
    row = mixes.stored(session, mix_id)
    if row is None:
        raise ValueError(f"stored mix {mix_id} is gone")
    return json.loads(zstandard.ZstdDecompressor().decompress(row.body))  # type: ignore[no-any-return]


def _group(ep: Episode, split_by: str) -> str:
    if split_by in LABEL_KEYS:
        return str(getattr(ep, split_by) or "")
    return str((ep.extra or {}).get(split_by, ""))


def _keep(entry: dict[str, Any], values: dict[str, float | None]) -> tuple[int, int] | None:
    """The manifest's keep range (trim=true manifests carry it), else the stored one."""
    k = entry.get("keep")
    if k and all(isinstance(v, (int, float)) and math.isfinite(v) for v in k):
        return int(k[0]), int(k[1])
    lo, hi = values.get("keep_start"), values.get("keep_end")
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    return int(lo), int(hi)


def _loader(
    blobs: BlobStore,
    limits: Limits,
    ep: Episode,
    mapping: Any,
    base: dict[str, Any],
    cameras: list[str] | None,
) -> Callable[[], SourceEpisode]:
    sha = ep.sha256

    def load() -> SourceEpisode:
        if not blobs.exists(sha):  # lost from the store since: skipped, and said so
            raise ValueError("the stored file is missing from the blob store")
        try:
            with blobs.local_file(sha) as path:
                decoded = decode_episode(path, mapping, limits)
                cams = read_cameras(path, limits, cameras) if cameras != [] else None
        except DecodeError as exc:
            raise ValueError(str(exc)) from None
        if decoded.mismatched:  # its columns are not the dataset's: skipped, and said so
            role, why = sorted(decoded.mismatched.items())[0]
            raise ValueError(f"its {role}s do not fit the dataset's dimension order: {why}")
        act, obs = decoded.streams["action"], decoded.streams.get("observation")
        source = SourceEpisode(**base)
        source.action_ns, source.action = act.log_time_ns, act.values
        if obs is not None and len(obs):
            source.state_ns, source.state = obs.log_time_ns, obs.values
        if cams is not None:
            for topic, cam in cams.cameras.items():
                source.cameras[camera_key(topic)] = Camera(cam.times_ns, cam.frames, cam.errors)
            source.provenance["cameras_not_exported"] = cams.not_exported
        return source

    return load


def plan(
    session: Session, blobs: BlobStore, limits: Limits, row: Export
) -> tuple[list[Planned], Options, list[dict[str, str]]]:
    """What to write, in the manifest's order of first listing, and what is already gone."""
    manifest = _manifest(session, row.mix_id)
    o = row.options
    repeats: dict[str, int] = {}
    entry_of: dict[str, dict[str, Any]] = {}
    for e in manifest["entries"]:
        repeats[e["episode_id"]] = repeats.get(e["episode_id"], 0) + 1
        entry_of.setdefault(e["episode_id"], e)
    ids = list(repeats)
    episodes: dict[str, Episode] = {}
    reasons_of: dict[str, list[str]] = {}
    verdicts: dict[str, str] = {}
    keeps: dict[str, dict[str, float | None]] = {}
    # In batches: a manifest may list 10^5 episodes, more than one IN (...) may bind.
    for lo in range(0, len(ids), BATCH):
        part = ids[lo : lo + BATCH]
        for ep in session.scalars(select(Episode).where(Episode.id.in_(part))):
            episodes[ep.id] = ep
        for eid, reason in session.execute(
            select(EpisodeFlag.episode_id, EpisodeFlag.reason).where(
                EpisodeFlag.episode_id.in_(part)
            )
        ):
            reasons_of.setdefault(eid, []).append(reason)
        verdicts.update(verdicts_of(session, part))
        for eid, name, value in session.execute(
            select(EpisodeMetric.episode_id, EpisodeMetric.name, EpisodeMetric.value).where(
                EpisodeMetric.episode_id.in_(part),
                EpisodeMetric.name.in_(("keep_start", "keep_end")),
            )
        ):
            keeps.setdefault(eid, {})[name] = value
    maps = {
        d: mapping_of(get_config(session, d))
        for d in sorted({e.dataset for e in episodes.values()})
    }
    gone = [
        {"episode": i, "reason": "deleted since the manifest was stored"}
        for i in ids
        if i not in episodes
    ]
    planned: list[Planned] = []
    for eid in ids:
        if eid not in episodes:
            continue
        ep = episodes[eid]
        group = _group(ep, str(o.get("split_by", "robot_id")))
        reasons = sorted(reasons_of.get(eid, []))
        verdict = verdicts.get(eid, "")
        weight = float(o.get("flagged_weight", 1.0)) if reasons and not verdict else 1.0
        base: dict[str, Any] = {
            "key": eid,
            "task": ep.task,
            "action_ns": np.empty(0, np.int64),
            "action": np.empty((0, 0)),
            "provenance": {
                "episode_id": eid,
                "sha256": ep.sha256,
                "dataset": ep.dataset,
                "robot_id": ep.robot_id,
                "operator": ep.operator or "",
                "embodiment": ep.embodiment,
                "success": "" if ep.success is None else str(ep.success).lower(),
                "flags": reasons,
                "verdict": verdict,
            },
            "keep": _keep(entry_of[eid], keeps.get(eid, {})),
            "repeats": repeats[eid],
            "weight": weight,
            "group": group,
            "sha256": ep.sha256,
        }
        planned.append(
            Planned(
                eid,
                ep.sha256,
                group,
                _loader(blobs, limits, ep, maps[ep.dataset], base, o.get("cameras")),
            )
        )
    first: dict[str, Any] = next(iter(manifest.get("mappings", {}).values()), {})
    names = {
        "action": list((first.get("action") or {}).get("names") or []),
        "observation.state": list((first.get("observation") or {}).get("names") or []),
    }
    embodiments = sorted({e.embodiment for e in episodes.values() if e.embodiment})
    options = Options(
        format=row.format,
        trim=bool(o.get("trim", True)),
        fps=o.get("fps"),
        validation=float(o.get("validation", 0.0)),
        split_seed=int(o.get("split_seed", 0)),
        names=names,
        robot_type=embodiments[0] if len(embodiments) == 1 else "",
    )
    return planned, options, gone


def run(
    factory: sessionmaker[Session],
    blobs: BlobStore,
    limits: Limits,
    tmp_root: Path,
    payload: dict[str, Any],
) -> dict[str, Any]:
    eid = str(payload["export_id"])
    with reading(factory) as s:
        row = repository.get(s, eid)
        if row is None:
            raise ValueError(f"export {eid} is gone")
        planned, options, gone = plan(s, blobs, limits, row)
        mix_id, fmt = row.mix_id, row.format
    last = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.monotonic()
        if now - last[0] >= PROGRESS_EVERY_S or done == total:
            last[0] = now
            with transaction(factory) as s:
                repository.progress(s, eid, done, total)

    tmp_root.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="export-", dir=tmp_root))
    try:
        progress(0, len(planned))
        report = write(planned, work / "dataset", options, progress)
        report.skipped = gone + report.skipped
        tar = work / "export.tar"
        pack(work / "dataset", tar, f"{mix_id[:12]}-{fmt}")
        h = hashlib.sha256()
        staged = blobs.stage()
        try:
            with open(tar, "rb") as f:
                while piece := f.read(1 << 20):
                    h.update(piece)
                    staged.write(piece)
            staged.commit(h.hexdigest())
        except BaseException:
            staged.abort()
            raise
        return {
            "sha256": h.hexdigest(),
            "size_bytes": tar.stat().st_size,
            "report": report.as_dict(),
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)


def store(session: Session, payload: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    """Mark the export done in the transaction that finishes its job."""
    from service.events.repository import emit

    eid = str(payload["export_id"])
    repository.finish(
        session,
        eid,
        state="done",
        sha256=result["sha256"],
        size_bytes=result["size_bytes"],
        report=result["report"],
        error=None,
    )
    emit(
        session,
        "exported",
        "",
        "",
        export_id=eid,
        sha256=result["sha256"],
        episodes=result["report"]["episodes"],
    )
    return {"export_id": eid, "sha256": result["sha256"]}


def failed(session: Session, payload: dict[str, Any], error: str) -> None:
    from service.events.repository import emit

    eid = str(payload.get("export_id", ""))
    repository.finish(session, eid, state="failed", error=error)
    emit(session, "export_failed", "", "", export_id=eid, error=error)

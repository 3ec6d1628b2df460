"""`write`: episodes in, a LeRobot or robomimic dataset out, with a report of what happened."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from winnow_client.export import frames as fr
from winnow_client.export.lerobot import LeRobotWriter
from winnow_client.export.robomimic import RobomimicWriter
from winnow_client.export.source import SourceEpisode
from winnow_client.export.split import split as split_groups

FORMATS = ("lerobot-v3", "lerobot-v2.1", "hdf5")
LEROBOT_VERSION = {"lerobot-v3": "v3.0", "lerobot-v2.1": "v2.1"}


@dataclass(frozen=True)
class Options:
    format: str = "lerobot-v3"
    trim: bool = True
    fps: int | None = None  # resample every stream to this rate; None keeps the clocks
    validation: float = 0.0  # fraction of episodes held out, whole groups at a time
    split_seed: int = 0
    # dimension names per feature ("action", "observation.state"), from the dataset config
    names: dict[str, list[str]] = field(default_factory=dict)
    robot_type: str = ""

    def __post_init__(self) -> None:
        if self.format not in FORMATS:
            raise ValueError(f"format must be one of {', '.join(FORMATS)}, not {self.format!r}")
        if self.fps is not None and not (0 < self.fps <= 10_000):
            raise ValueError("fps must be in (0, 10000]")
        if not 0.0 <= self.validation < 1.0:
            raise ValueError("validation must be in [0, 1)")


@dataclass(frozen=True)
class Planned:
    """An episode to export before it is decoded: what the split needs, and how to load it."""

    key: str
    sha256: str
    group: str
    load: Callable[[], SourceEpisode]


@dataclass
class Report:
    format: str
    episodes: int = 0
    frames: int = 0
    fps: float = 0.0
    features: list[str] = field(default_factory=list)
    skipped: list[dict[str, str]] = field(default_factory=list)  # episode, reason
    unaligned: list[dict[str, str]] = field(default_factory=list)  # episode, stream, reason
    bad_frames: list[dict[str, Any]] = field(default_factory=list)  # episode, camera, frames
    held: list[dict[str, Any]] = field(default_factory=list)  # episode, stream, frames
    warnings: list[str] = field(default_factory=list)
    splits: dict[str, Any] = field(default_factory=dict)
    repeats: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


Progress = Callable[[int, int], None]


def _order(
    planned: Sequence[Planned], validation: float, seed: int
) -> tuple[list[int], list[bool], dict[str, Any]]:
    if validation <= 0 or len(planned) < 2:
        return list(range(len(planned))), [False] * len(planned), {}
    s = split_groups([p.group for p in planned], [p.sha256 for p in planned], validation, seed)
    order = [i for i in range(len(planned)) if not s.validation[i]] + [
        i for i in range(len(planned)) if s.validation[i]
    ]
    return order, s.validation, {"groups": s.groups}


def write(
    planned: Sequence[Planned],
    out_dir: Path,
    options: Options,
    progress: Progress | None = None,
) -> Report:
    """Decode and write each episode in turn (one in memory at a time), train side first."""
    report = Report(options.format)
    order, is_val, split_info = _order(planned, options.validation, options.split_seed)
    version = LEROBOT_VERSION.get(options.format)
    lerobot = LeRobotWriter(out_dir, version, options.names) if version else None
    hdf5 = None if version else RobomimicWriter(out_dir, options.names)
    fps = options.fps
    clock_fps: float | None = None
    written = {"train": 0, "validation": 0}
    jitter = 0.0
    for done, i in enumerate(order):
        p = planned[i]
        try:
            ep = p.load()
            frames = fr.build(ep, fps, options.trim)
        except ValueError as exc:
            report.skipped.append({"episode": p.key, "reason": str(exc)})
            if progress:
                progress(done + 1, len(order))
            continue
        for name, cam in sorted(ep.cameras.items()):
            if cam.errors:
                report.bad_frames.append({"episode": p.key, "camera": name, "frames": cam.errors})
        for topic, why in sorted((ep.provenance.get("cameras_not_exported") or {}).items()):
            report.unaligned.append({"episode": p.key, "stream": topic, "reason": why})
        for stream, k in sorted(frames.held.items()):
            report.held.append({"episode": p.key, "stream": stream, "frames": k})
        for stream, why in sorted(frames.unaligned.items()):
            report.unaligned.append({"episode": p.key, "stream": stream, "reason": why})
        writer: Any = lerobot if lerobot is not None else hdf5
        gone = writer.missing(frames)
        if gone:
            report.skipped.append(
                {
                    "episode": p.key,
                    "reason": "cannot supply " + ", ".join(gone) + " (see unaligned)",
                }
            )
        else:
            rate = 1e9 / fr.median_period_ns(frames.time_ns)
            if clock_fps is None:
                clock_fps = fps or round(rate)
            elif fps is None and abs(rate - clock_fps) > 0.01 * clock_fps:
                report.warnings.append(
                    f"episode {p.key} runs at {rate:.2f} Hz, the export at {clock_fps} Hz"
                )
            period = 1.0 / clock_fps
            jitter = max(jitter, float(np.max(np.abs(np.diff(frames.seconds) - period))))
            side = "validation" if is_val[i] else "train"
            if hdf5 is not None:
                hdf5.add(ep, frames, is_val[i])
            else:
                assert lerobot is not None
                lerobot.add(ep, frames)
            written[side] += 1
            report.episodes += 1
            report.frames += len(frames)
        if progress:
            progress(done + 1, len(order))
    report.fps = float(clock_fps or fps or 0)
    if fps is None and jitter > 1e-4:
        report.warnings.append(
            f"frame times deviate from 1/fps by up to {jitter * 1e3:.2f} ms: LeRobot's v2.1 "
            "reader refuses more than 0.1 ms unless tolerance_s is raised; pass fps to resample"
        )
    train, val = written["train"], written["validation"]
    splits = {"train": f"0:{train}"}
    if options.validation > 0:
        splits["validation"] = f"{train}:{train + val}"
        report.splits = {"episodes": dict(written), **split_info}
        if val == 0:
            report.warnings.append("the validation side is empty (too few groups to split)")
    if lerobot is not None:
        info = lerobot.finish(round(report.fps), options.robot_type, splits)
        report.features = sorted(info["features"])
        report.repeats = "written once; meta/winnow_weights.parquet carries the repeats"
    else:
        assert hdf5 is not None
        hdf5.finish(options.robot_type or "winnow", options.validation > 0)
        report.features = ["actions", *[f"obs/{k}" for k in hdf5.keys or ()]]
        report.repeats = "one demo per listing (hard links)"
    return report

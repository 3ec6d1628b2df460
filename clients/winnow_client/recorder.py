"""Write an episode as Winnow expects it, from a robot's Python control loop.

    with EpisodeRecorder("ep.mcap", dataset="pick", task="pick up the cup") as rec:
        for t_ns, action, state in loop():
            rec.action(t_ns, action)
            rec.observation(t_ns, state)
        rec.success = True

Messages are JSON (`{"data": [floats]}`) on `/action` and `/observation/state`, the topics
Winnow maps by default; chunks are zstd-compressed when `zstandard` is installed. The episode's
fields go into the `episode` Metadata record (docs/mcap-convention.md). The file is written
to `<path>.part` and renamed on a clean close, so a crash never leaves a file that looks done.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

ACTION_TOPIC = "/action"
OBSERVATION_TOPIC = "/observation/state"


class EpisodeRecorder:
    def __init__(
        self,
        path: str | Path,
        *,
        dataset: str,
        task: str = "",
        embodiment: str = "",
        robot_id: str = "",
        operator: str = "",
        success: bool | None = None,
        compression: str = "zstd",
        extra: dict[str, str] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.meta = {
            "dataset": dataset,
            "task": task,
            "embodiment": embodiment,
            "robot_id": robot_id,
            "operator": operator,
            **(extra or {}),
        }
        self.success = success
        self._tmp = self.path.with_name(self.path.name + ".part")
        self._file: IO[bytes] = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()
        kind = CompressionType.NONE
        if compression == "zstd":
            try:
                import zstandard  # noqa: F401

                kind = CompressionType.ZSTD
            except ImportError:
                pass
        self._writer = Writer(self._file, compression=kind)
        self._writer.start(profile="", library="winnow-client")
        self._channels = {
            topic: self._writer.register_channel(topic, "json", 0)
            for topic in (ACTION_TOPIC, OBSERVATION_TOPIC)
        }
        self._seq = {topic: 0 for topic in self._channels}
        self._closed = False

    def _add(self, topic: str, t_ns: int, values: Sequence[float] | Any) -> None:
        data = json.dumps({"data": [float(v) for v in values]}, allow_nan=True).encode()
        self._writer.add_message(
            self._channels[topic], int(t_ns), data, int(t_ns), sequence=self._seq[topic]
        )
        self._seq[topic] += 1

    def action(self, t_ns: int, values: Sequence[float] | Any) -> None:
        self._add(ACTION_TOPIC, t_ns, values)

    def observation(self, t_ns: int, values: Sequence[float] | Any) -> None:
        self._add(OBSERVATION_TOPIC, t_ns, values)

    def close(self) -> Path:
        if not self._closed:
            meta = {k: v for k, v in self.meta.items() if v}
            if self.success is not None:
                meta["success"] = "true" if self.success else "false"
            self._writer.add_metadata("episode", meta)
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self._tmp, self.path)
            self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the partial file (an episode that should not be uploaded)."""
        if not self._closed:
            self._file.close()
            self._tmp.unlink(missing_ok=True)
            self._closed = True

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

"""Cut a session recording into episodes at the marks its recorder left on a topic.

Some collection setups record a whole session into one file and mark each demonstration on
a topic: a teleop GUI's recording flag (`std_msgs/Bool`, true while an episode is on), an
episode counter or the instruction published at each start, a `std_msgs/Empty` at each
start. Uploaded whole, such a session is one long episode: too long, judged as one motion,
with one label for twenty demonstrations. `winnow-client split` writes one MCAP per episode.

Two ways to read the marks (`mode`):
- `level`: the mark holds a state that reads as true or false (`true`/`false`, `1`/`0`,
  `start`/`stop`, `recording`/`idle`); an episode is each span while it reads true.
- `start`: each mark starts an episode, which runs until the next one (or the end of the
  file): every message of a topic without a value (`std_msgs/Empty`), or each change of
  its value (a counter, an instruction) otherwise.
`auto` (the default) is `level` when every mark reads as true or false, else `start`.

Each episode's file holds every message logged in its span (the marks' own included), the
last message before it of each latched topic (a robot description, static transforms, as
a subscriber joining then would get them), the session's schemas, channels, Metadata
records and attachments, and a `winnow_split` Metadata record naming the session, the
episode's index and span.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

from winnow_client.dataset import decode_message, decoder_factories, messages
from winnow_client.vectors import select

Mode = Literal["auto", "level", "start"]
SPLIT_RECORD = "winnow_split"
_TRUE = {"true", "1", "yes", "on", "start", "started", "begin", "recording", "active"}
_FALSE = {"false", "0", "no", "off", "stop", "stopped", "end", "idle", "done", "inactive"}


class SplitError(ValueError):
    """A session that cannot be cut as asked, and why."""


@dataclass(frozen=True)
class Span:
    start_ns: int
    end_ns: int  # exclusive; past the last message for the file's last episode


def marks(path: Path, topic: str, field: str | None = None) -> list[tuple[int, Any]]:
    """(log time, value) of every message on `topic`, in log-time order; the value is the
    field's (`data` where the message has one and no field is named), None for a message
    with no fields."""
    factories = decoder_factories()
    decoders: dict[int, Any] = {}
    out: list[tuple[int, Any]] = []
    with open(path, "rb") as f:
        for schema, channel, message in messages(f, topics=[topic]):
            decoded = decode_message(decoders, factories, schema, channel, message.data)
            out.append((message.log_time, _value(decoded, field)))
    return sorted(out, key=lambda m: m[0])


def _value(decoded: Any, field: str | None) -> Any:
    if field:
        return select(decoded, field)
    if isinstance(decoded, Mapping):
        return decoded.get("data") if "data" in decoded else (dict(decoded) or None)
    if hasattr(decoded, "data"):
        return decoded.data
    slots = getattr(decoded, "__slots__", None) or getattr(decoded, "DESCRIPTOR", None)
    return None if not slots else decoded


def truth(value: Any) -> bool | None:
    """A mark's value as a state: True, False, or None where it reads as neither."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int | float) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        v = value.strip().lower()
        return True if v in _TRUE else False if v in _FALSE else None
    return None


def spans(found: list[tuple[int, Any]], end_ns: int, mode: Mode = "auto") -> list[Span]:
    """The episodes the marks make (`mode`: see the module's notes)."""
    if not found:
        return []
    states = [truth(v) for _, v in found]
    if mode == "auto":
        mode = "level" if all(s is not None for s in states) else "start"
    out: list[Span] = []
    if mode == "level":
        if any(s is None for s in states):
            bad = next(v for (_, v), s in zip(found, states, strict=True) if s is None)
            raise SplitError(f"a mark reads as neither true nor false: {bad!r}")
        began: int | None = None
        for (t, _), on in zip(found, states, strict=True):
            if on and began is None:
                began = t
            elif not on and began is not None:
                out.append(Span(began, t))
                began = None
        if began is not None:
            out.append(Span(began, end_ns))
        return out
    starts = [
        t
        for i, (t, v) in enumerate(found)
        if v is None or i == 0 or _key(v) != _key(found[i - 1][1])
    ]
    return [Span(a, b) for a, b in zip(starts, [*starts[1:], end_ns], strict=True)]


def _key(value: Any) -> str:
    try:
        return json.dumps(value, sort_keys=True, default=str)
    except (TypeError, ValueError):
        return repr(value)


def split(
    path: Path,
    topic: str,
    out_dir: Path,
    *,
    field: str | None = None,
    mode: Mode = "auto",
) -> list[tuple[Path, Span]]:
    """Write one MCAP per episode of the session at `path` into `out_dir`
    (`<stem>_000.mcap`, ...); each is written under another name and renamed when complete."""
    from mcap.reader import make_reader

    found = marks(path, topic, field)
    if not found:
        raise SplitError(f"{path}: no message on {topic}; nothing marks an episode")
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        records = [(r.name, dict(r.metadata)) for r in reader.iter_metadata()]
        attachments = list(reader.iter_attachments())
        summary = reader.get_summary()
        end = (summary.statistics.message_end_time + 1) if summary and summary.statistics else 0
        end = max(end, found[-1][0] + 1)
        cut = spans(found, end, mode)
        if not cut:
            raise SplitError(f"{path}: the marks on {topic} never read true; no episode")
        out_dir.mkdir(parents=True, exist_ok=True)
        writer = _Segments(path, out_dir, header.profile, records, attachments, topic, cut)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                writer.add(schema, channel, message)
            writer.finish()
        except BaseException:
            writer.abort()  # the episodes written stand; the one being written is dropped
            raise
    return writer.done


def latched(channel: Any) -> bool:
    """A topic whose last message stands for later subscribers (a robot description, static
    transforms): ROS 1's `latching`, ROS 2's transient-local durability (rosbag2 keeps the
    QoS in the channel's metadata)."""
    meta = channel.metadata or {}
    if meta.get("latching") == "1":
        return True
    qos = meta.get("offered_qos_profiles", "")
    return "durability: 1" in qos or "durability: transient_local" in qos


class _Segments:
    """Routes messages, in log-time order, to the file of the span they fall in."""

    def __init__(
        self,
        source: Path,
        out_dir: Path,
        profile: str,
        records: list[tuple[str, dict[str, str]]],
        attachments: Iterable[Any],
        topic: str,
        cut: list[Span],
    ) -> None:
        self.source, self.out_dir, self.profile = source, out_dir, profile
        self.records, self.attachments, self.topic, self.cut = (
            records,
            list(attachments),
            topic,
            cut,
        )
        self.i = 0
        self.done: list[tuple[Path, Span]] = []
        self._open: tuple[Any, IO[bytes], str, Path] | None = None
        self._channels: dict[int, int] = {}
        self._schemas: dict[int, int] = {}
        self._latched: dict[int, tuple[Any, Any, Any]] = {}  # channel id -> its last message

    def add(self, schema: Any, channel: Any, message: Any) -> None:
        t = message.log_time
        while self.i < len(self.cut) and t >= self.cut[self.i].end_ns:
            self._finish()
            self.i += 1
        inside = self.i < len(self.cut) and t >= self.cut[self.i].start_ns
        if inside:
            if self._open is None:  # a new episode: what latched topics hold goes first
                for held in list(self._latched.values()):
                    self._write(*held)
            self._write(schema, channel, message)
        if latched(channel):
            self._latched[channel.id] = (schema, channel, message)

    def _write(self, schema: Any, channel: Any, message: Any) -> None:
        w = self._writer()
        cid = self._channels.get(channel.id)
        if cid is None:
            sid = 0
            if schema is not None:
                sid = self._schemas.get(schema.id, 0)
                if not sid:
                    sid = self._schemas[schema.id] = w.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
            cid = self._channels[channel.id] = w.register_channel(
                channel.topic, channel.message_encoding, sid, dict(channel.metadata)
            )
        w.add_message(cid, message.log_time, message.data, message.publish_time, message.sequence)

    def _writer(self) -> Any:
        if self._open is None:
            from mcap.writer import CompressionType, Writer

            final = self.out_dir / f"{self.source.stem}_{self.i:03d}.mcap"
            fd, tmp = tempfile.mkstemp(dir=self.out_dir, prefix=".winnow-split-", suffix=".mcap")
            f = os.fdopen(fd, "wb")
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start(profile=self.profile, library=f"winnow-client, split from {self.source.name}")
            self._open = (w, f, tmp, final)
            self._channels, self._schemas = {}, {}
        return self._open[0]

    def _finish(self) -> None:
        if self._open is None:
            return
        w, f, tmp, final = self._open
        span = self.cut[self.i]
        for name, values in self.records:
            w.add_metadata(name, values)
        for a in self.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.add_metadata(
            SPLIT_RECORD,
            {
                "session": self.source.name,
                "index": str(self.i),
                "episodes": str(len(self.cut)),
                "marks": self.topic,
                "start_ns": str(span.start_ns),
                "end_ns": str(span.end_ns),
            },
        )
        w.finish()
        f.flush()
        os.fsync(f.fileno())
        f.close()
        self._open = None
        os.replace(tmp, final)
        self.done.append((final, span))

    def finish(self) -> None:
        self._finish()

    def abort(self) -> None:
        if self._open is not None:
            _, f, tmp, _ = self._open
            self._open = None
            f.close()
            Path(tmp).unlink(missing_ok=True)

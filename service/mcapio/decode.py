"""Decode an episode's mapped topics into typed arrays: the adapter's public entry point."""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from service.mcapio.fastpath import INTEGERS, fixed_layout, json_channel
from service.mcapio.format import FormatError
from service.mcapio.gather import rows_at
from service.mcapio.labels import MAX_TRIED, LabelTopic, TopicLabel, read_label
from service.mcapio.reader import Batch, ChannelInfo, Limits, SchemaInfo, read_messages
from service.mcapio.values import (
    DEFAULT_FILL,
    Names,
    arranged,
    by_name,
    by_name_needed,
    clock_offset,
    continuous,
    default_for,
    describe_rule,
    explain,
    fields_of,
    is_clock,
    join,
    joint_names,
    named_by_joints,
    offset_note,
    on_clock,
    select,
    suspicious_dims,
    time_parts,
    vector,
    without,
)

if TYPE_CHECKING:
    from service.mcapio.cameras import CameraSample, CameraSampler


class DecodeError(Exception):
    """The one error the adapter raises: the file, topic and reason in plain words."""


@dataclass(frozen=True)
class TopicMapping:
    topic: str
    field: str | None = None
    # The dataset's dimension order (winnow_client.layout); None: not pinned yet.
    names: tuple[str, ...] | None = None
    # Topics joined onto this one's steps (winnow_client.join), each with its own field.
    join: tuple[TopicMapping, ...] = ()
    fill: str | None = None  # a joined topic's: "hold" or "interpolate"; None: the role's
    # The steps' clock: None for each message's log time, "publish_time", or a field path to
    # a time in the message ("header.stamp").
    clock: str | None = None
    drop: tuple[str, ...] = ()  # dimension names left out (a joint that never has a reading)

    def same_source(self, other: TopicMapping) -> bool:
        """Whether both read the same dimensions (their order aside)."""
        mine = (self.topic, self.field, self.join, self.drop)
        return mine == (other.topic, other.field, other.join, other.drop)


@dataclass(frozen=True)
class Stream:
    topic: str
    log_time_ns: npt.NDArray[np.int64]  # sorted ascending
    values: npt.NDArray[np.float64]  # shape (n, d)
    names: tuple[str, ...] = ()  # one per dimension
    out_of_order: int = 0  # messages logged with an earlier time than the one before

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])


@dataclass
class DecodedEpisode:
    streams: dict[str, Stream]  # by role: "action", "observation"
    read_path: str  # "indexed", "stream", or "truncated" (a file cut short, read to its cut)
    missing: list[str] = field(default_factory=list)  # roles whose topic had no messages
    decoders: dict[str, str] = field(default_factory=dict)  # role -> "fast" or "generic"
    # role -> what was decoded and how: topic, field, schema, rule, dimension names, the clock
    # fields left out and notes on ambiguous dimensions (shown in the episode detail).
    decoding: dict[str, dict[str, Any]] = field(default_factory=dict)
    topics: list[str] = field(default_factory=list)  # every topic of the file
    # Camera topics sampled for scoring (decode_episode(..., cameras=CameraSampler())).
    cameras: dict[str, CameraSample] = field(default_factory=dict)
    cameras_not_scored: dict[str, str] = field(default_factory=dict)  # topic -> why
    # role -> why its dimensions do not fit the dataset's order (flagged dimension_mismatch)
    mismatched: dict[str, str] = field(default_factory=dict)
    # role -> its joined topics that hold no message (flagged missing_stream)
    missing_joined: dict[str, list[str]] = field(default_factory=dict)
    # label -> what the topic the dataset reads it from says (decode_episode(..., labels=))
    labels: dict[str, TopicLabel] = field(default_factory=dict)


Decoder = Callable[[bytes], Any]
F64 = npt.NDArray[np.float64]


def _json_decoder(data: bytes) -> Any:
    return json.loads(data)


def preload() -> None:
    """Import what decoding imports on first use (the ROS 1, ROS 2 and protobuf decoders,
    numpy's masked arrays behind `np.unique`), so a worker pays ~0.1 s for them when it
    starts, not inside its first batch."""
    import importlib

    for name in ("mcap_protobuf.decoder", "mcap_ros1.decoder", "mcap_ros2.decoder", "numpy.ma"):
        importlib.import_module(name)


def _make_decoder(channel: ChannelInfo, schema: SchemaInfo | None) -> Decoder:
    encoding = channel.message_encoding
    if encoding == "json":
        return _json_decoder
    if schema is None:
        raise DecodeError(f"topic {channel.topic!r}: encoding {encoding!r} needs a schema")
    from mcap.records import Schema

    record = Schema(id=schema.id, name=schema.name, encoding=schema.encoding, data=schema.data)
    factory: Any
    if encoding == "cdr":
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        factory = Ros2Factory()
    elif encoding == "protobuf":
        from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory

        factory = ProtobufFactory()
    elif encoding == "ros1":
        from mcap_ros1.decoder import DecoderFactory as Ros1Factory

        factory = Ros1Factory()
    else:
        raise DecodeError(
            f"topic {channel.topic!r}: message encoding {encoding!r} is not supported "
            "(json, cdr, protobuf, ros1)"
        )
    decoder = factory.decoder_for(encoding, record)
    if decoder is None:
        raise DecodeError(
            f"topic {channel.topic!r}: no decoder for encoding {encoding!r} with schema "
            f"encoding {schema.encoding!r}"
        )
    return decoder  # type: ignore[no-any-return]


@dataclass
class Pending:
    channel: ChannelInfo
    schema: SchemaInfo | None
    batches: list[Batch] = field(default_factory=list)

    def times(self) -> npt.NDArray[np.int64]:
        parts = [np.asarray(b.times, dtype=np.int64) for b in self.batches]
        return np.concatenate(parts) if parts else np.empty(0, dtype=np.int64)

    def __len__(self) -> int:
        return sum(len(b.times) for b in self.batches)

    def payloads(self) -> list[bytes]:
        return [
            b.data[s:e]
            for b in self.batches
            for s, e in zip(
                np.asarray(b.starts).tolist(), np.asarray(b.stops).tolist(), strict=True
            )
        ]

    def matrix(self) -> npt.NDArray[np.uint8] | None:
        """All payloads as one (n, width) byte matrix, when they share one width."""
        parts = []
        width = None
        for b in self.batches:
            starts = np.asarray(b.starts, dtype=np.int64)
            sizes = np.asarray(b.stops, dtype=np.int64) - starts
            if sizes.size == 0:
                continue
            if width is None:
                width = int(sizes[0])
            if width == 0 or np.any(sizes != width):
                return None
            raw = np.frombuffer(b.data, dtype=np.uint8)
            parts.append(rows_at(raw, starts, width))
        return np.concatenate(parts) if parts else None


class _Collector:
    """Keeps the raw payloads of mapped channels; decoding happens per channel afterwards."""

    def __init__(
        self,
        mapping: dict[str, TopicMapping],
        cameras: CameraSampler | None = None,
        labels: Mapping[str, LabelTopic] | None = None,
    ) -> None:
        self.topics = {t.topic for m in mapping.values() for t in (m, *m.join)}
        self.topics |= {ref.topic for ref in (labels or {}).values()}
        self.seen: set[str] = set()  # every topic the file has, for "no messages on X"
        self.pending: dict[int, Pending] = {}
        self.cameras = cameras

    def wanted(self, channel: ChannelInfo, schema: SchemaInfo | None) -> bool:
        self.seen.add(channel.topic)
        if channel.topic in self.topics:
            return True
        return self.cameras is not None and self.cameras.wants(channel, schema)

    def on_batch(self, channel: ChannelInfo, schema: SchemaInfo | None, batch: Batch) -> None:
        if self.cameras is not None and channel.topic not in self.topics:
            if channel.topic in self.cameras.not_scored:
                return
            try:
                decoder = channel_decoder(Pending(channel, schema))
            except DecodeError as exc:  # an unmapped camera cannot fail the episode
                self.cameras.not_scored[channel.topic] = str(exc)
                return
            self.cameras.on_batch(channel, schema, batch, decoder)
            return
        p = self.pending.get(channel.id)
        if p is None:
            p = self.pending[channel.id] = Pending(channel, schema)
        p.batches.append(_compact(batch) if self.cameras is not None else batch)


def _compact(batch: Batch) -> Batch:
    """The batch with its payloads copied out of the chunk, when they are a small part of it
    (camera frames in the same chunk): a kept batch must not keep the whole chunk alive."""
    starts = np.asarray(batch.starts, dtype=np.int64)
    stops = np.asarray(batch.stops, dtype=np.int64)
    sizes = stops - starts
    if int(sizes.sum()) * 4 >= len(batch.data):
        return batch
    data = b"".join(batch.data[a:b] for a, b in zip(starts.tolist(), stops.tolist(), strict=True))
    new_stops = np.cumsum(sizes)
    return Batch(data, batch.times, new_stops - sizes, new_stops)


@functools.lru_cache(maxsize=128)
def _cached_decoder(
    encoding: str, sid: int, name: str, schema_encoding: str, data: bytes, topic: str
) -> Decoder:
    # Building a decoder parses the schema (genpy even compiles code): once per schema and
    # process, not once per episode.
    channel = ChannelInfo(0, sid, topic, encoding)
    schema = SchemaInfo(sid, name, schema_encoding, data) if schema_encoding or data else None
    return _make_decoder(channel, schema)


def channel_decoder(p: Pending) -> Decoder:
    s = p.schema
    try:
        return _cached_decoder(
            p.channel.message_encoding,
            s.id if s else 0,
            s.name if s else "",
            s.encoding if s else "",
            s.data if s else b"",
            p.channel.topic,
        )
    except DecodeError:
        raise
    except Exception as exc:
        name = s.name if s else "?"
        raise DecodeError(
            f"topic {p.channel.topic!r}: schema {name!r} cannot be parsed: "
            f"{type(exc).__name__}: {exc}"
        ) from None


def _message(topic: str, decoder: Decoder, payload: bytes) -> Any:
    try:
        return decoder(payload)
    except Exception as exc:
        raise DecodeError(
            f"topic {topic!r}: a message does not decode: {type(exc).__name__}: {exc}"
        ) from None


def _vector_error(topic: str, selector: str | None, exc: Exception) -> DecodeError:
    return DecodeError(f"topic {topic!r}, field {selector!r}: {exc}")


def _row_fn(
    topic: str, decoder: Decoder, schema: str, selector: str | None
) -> Callable[[bytes], list[float]]:
    def row(payload: bytes) -> list[float]:
        message = _message(topic, decoder, payload)
        try:
            return vector(message, schema, selector)
        except (KeyError, IndexError, TypeError) as exc:
            raise _vector_error(topic, selector, exc) from None

    return row


@dataclass
class _PerMessage:
    """A channel's vectors with the joint names each message gives them (JointState), in the
    order of `Pending.times()`."""

    names: list[Names | None]
    rows: list[list[float]]


def _per_message(p: Pending, selector: str | None) -> _PerMessage:
    topic, decoder = p.channel.topic, channel_decoder(p)
    schema = p.schema.name if p.schema else ""
    names, rows = [], []
    for payload in p.payloads():
        message = _message(topic, decoder, payload)
        try:
            rows.append(vector(message, schema, selector))
        except (KeyError, IndexError, TypeError) as exc:
            raise _vector_error(topic, selector, exc) from None
        names.append(joint_names(message, schema, selector))
    return _PerMessage(names, rows)


def _describe(p: Pending, selector: str | None) -> dict[str, Any]:
    """How the channel's messages became vectors, from its first message."""
    schema = p.schema.name if p.schema else ""
    first = p.batches[0]
    payload = first.data[int(first.starts[0]) : int(first.stops[0])]
    try:
        walk = explain(_message(p.channel.topic, channel_decoder(p), payload), schema, selector)
    except (KeyError, IndexError, TypeError) as exc:
        raise DecodeError(f"topic {p.channel.topic!r}, field {selector!r}: {exc}") from None
    return {
        "topic": p.channel.topic,
        "field": selector,
        "schema": schema,
        "encoding": p.channel.message_encoding,
        "rule": describe_rule(schema, selector),
        "names": walk.names or [],
        "skipped": sorted(set(walk.skipped or [])),
    }


def _generic(topic: str, rows: list[list[float]]) -> F64:
    width = len(rows[0]) if rows else 0
    for i, r in enumerate(rows):
        if len(r) != width:
            raise DecodeError(
                f"topic {topic!r}: message {i} has {len(r)} values, earlier ones had {width}"
            )
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), width)


def _channel_values(p: Pending, selector: str | None, fast: bool) -> tuple[F64 | _PerMessage, str]:
    """The channel's (messages, dims) values and which path read them; a _PerMessage where
    its messages name different joints, to be assembled by name with the topic's others."""
    topic = p.channel.topic
    schema = p.schema.name if p.schema else ""
    row = _row_fn(topic, channel_decoder(p), schema, selector)
    if fast:
        if p.channel.message_encoding == "json":
            payloads = p.payloads()
            values = json_channel(payloads, selector, row)
            if values is not None:
                return values, "fast"
        else:
            matrix = p.matrix()
            if matrix is not None:
                # What fixes a layout: the same schema and selector at the same message width.
                key = (
                    p.channel.message_encoding,
                    schema,
                    p.schema.encoding if p.schema else "",
                    hash(p.schema.data) if p.schema else 0,
                    selector,
                    matrix.shape[1],
                )
                values = fixed_layout(matrix, row, key)
                if values is not None:
                    return values, "fast"
    if named_by_joints(schema, selector):
        each = _per_message(p, selector)
        if by_name_needed(each.names, each.rows):
            return each, "generic"
        return _generic(topic, each.rows), "generic"
    return _generic(topic, [row(payload) for payload in p.payloads()]), "generic"


def _clock(p: Pending, clock: str | None, fast: bool) -> npt.NDArray[np.int64]:
    """The channel's messages' times on the mapped clock, in `Pending.times()` order."""
    if clock is None or clock == "log_time":
        return p.times()
    if clock == "publish_time":  # the 8 bytes just before each payload (the record's layout)
        out = []
        for b in p.batches:
            starts = np.asarray(b.starts, dtype=np.int64)
            raw = np.frombuffer(b.data, dtype=np.uint8)
            out.append(np.ascontiguousarray(rows_at(raw, starts - 8, 8)).view("<u8")[:, 0])
        return np.concatenate(out).astype(np.int64) if out else np.empty(0, np.int64)
    topic, decoder = p.channel.topic, channel_decoder(p)

    def row(payload: bytes) -> list[float]:
        try:
            return time_parts(select(_message(topic, decoder, payload), clock))
        except (KeyError, IndexError, TypeError, AttributeError) as exc:
            why = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            raise DecodeError(f"topic {topic!r}: clock field {clock!r}: {why}") from None

    parts = None
    if fast and p.channel.message_encoding != "json":
        matrix = p.matrix()
        if matrix is not None:
            key = ("clock", p.channel.message_encoding, hash(p.schema.data) if p.schema else 0)
            parts = fixed_layout(matrix, row, (*key, clock, matrix.shape[1]), INTEGERS)
    if parts is None:
        parts = np.asarray([row(payload) for payload in p.payloads()], dtype=np.float64)
    if not parts.size:
        return np.empty(0, np.int64)
    return parts[:, 0].astype(np.int64) * 1_000_000_000 + parts[:, 1].astype(np.int64)


def _stream(
    role: str, m: TopicMapping, parts: list[Pending], fast: bool
) -> tuple[Stream, dict[str, Any], str]:
    """The topic's stream from its channels' messages, how it was decoded, and which path."""
    got = [_channel_values(p, m.field, fast) for p in parts]
    how = got[-1][1]
    times = np.concatenate([_clock(p, m.clock, fast) for p in parts])
    # Off log time, how far the recorder's clock runs ahead of this one: topics joined onto
    # this one are put on its clock by it (winnow_client.join.clock_offset).
    offset = (
        clock_offset(np.concatenate([p.times() for p in parts]), times)
        if m.clock not in (None, "log_time")
        else None
    )
    # Messages are taken in log-time order; how many arrived out of it is measured.
    late = int(np.count_nonzero(np.diff(times) < 0)) if times.size > 1 else 0
    info = _describe(parts[0], m.field)
    notes: list[str] = []
    joined = None
    schema = parts[0].schema.name if parts[0].schema else ""
    # Joint names decide where the topic's messages disagree, or where several channels (one
    # per driver) share it.
    if any(isinstance(v, _PerMessage) for v, _ in got) or (
        len(parts) > 1 and named_by_joints(schema, m.field)
    ):
        each = [
            v if isinstance(v, _PerMessage) else _per_message(p, m.field)
            for p, (v, _) in zip(parts, got, strict=True)
        ]
        try:
            joined = by_name(
                times,
                [n for e in each for n in e.names],
                [r for e in each for r in e.rows],
            )
        except ValueError as exc:
            raise DecodeError(f"topic {m.topic!r}: {exc}") from None
        if joined is None:  # the channels name the same joints alike
            got = [(_generic(m.topic, e.rows), how) for e in each]
    if joined is not None:
        times, values, info["names"] = joined.times, joined.values, joined.names
        notes.append(joined.note)
    else:
        arrays = [v for v, _ in got if not isinstance(v, _PerMessage)]
        if len({v.shape[1] for v in arrays}) > 1:
            raise DecodeError(f"topic {m.topic!r}: channels disagree on the vector width")
        order = np.argsort(times, kind="stable")
        times, values = times[order], np.concatenate(arrays)[order]
        if len(info["names"]) != values.shape[1]:
            info["names"] = [f"[{i}]" for i in range(values.shape[1])]
    if values.shape[0] and not values.shape[1]:
        raise _no_values(role, m, parts[0])
    info["first_ns"] = int(times[0]) if times.size else None  # the origin of its plots
    info["clock"] = m.clock or "log_time"
    if offset is not None:
        info["clock_offset_ns"] = offset
    # q and −q are one rotation, x and x + 2π one angle: neither is read as a jump.
    values, turned = continuous(info["names"], values)
    info["notes"] = notes + turned + suspicious_dims(info["names"], values)
    return Stream(m.topic, times, values, tuple(info["names"]), late), info, how


def _topic_label(label: str, ref: LabelTopic, collector: _Collector) -> TopicLabel:
    """A label read from its topic's messages; a topic that does not decode leaves the label
    unknown with a note, it does not fail the episode."""
    messages: list[tuple[int, bytes, Decoder]] = []
    for p in collector.pending.values():
        if p.channel.topic != ref.topic:
            continue
        try:
            decoder = channel_decoder(p)
        except DecodeError as exc:
            return TopicLabel(None, f"topic:{ref.topic}", f"{label} from {ref.topic}: {exc}")
        # Only the latest messages are read (a label mapped to a 1 kHz topic copies no more).
        times = p.times()
        ends = np.cumsum([len(b.times) for b in p.batches])
        for k in np.argsort(times, kind="stable")[-MAX_TRIED:].tolist():
            j = int(np.searchsorted(ends, k, side="right"))  # the batch holding message k
            b, i = p.batches[j], k - (int(ends[j - 1]) if j else 0)
            payload = b.data[int(b.starts[i]) : int(b.stops[i])]
            messages.append((int(times[k]), bytes(payload), decoder))
    return read_label(label, ref, messages)


def _no_values(role: str, m: TopicMapping, p: Pending) -> DecodeError:
    """A topic whose messages give no value at all (a velocity-controlled arm's JointState
    with `position` empty, a message of strings and clocks): what would, from its first
    message."""
    schema = p.schema.name if p.schema else ""
    first = p.batches[0]
    message = _message(
        m.topic, channel_decoder(p), first.data[int(first.starts[0]) : int(first.stops[0])]
    )
    d = default_for(schema)
    fields = [f for f in (d.parts[0][0], *d.selectable)] if d is not None else []
    fields += [name for name, _ in fields_of(message) or [] if name not in fields]
    have = []
    for name in fields:
        if name == m.field or is_clock(name, None):
            continue
        try:
            n = len(vector(message, schema, name))
        except (KeyError, IndexError, TypeError):
            continue
        if n:
            have.append(f"{name!r} holds {n}")
    what = f"field {m.field!r}" if m.field else describe_rule(schema, None)
    hint = (
        f"; in its first message {', '.join(have[:4])}: set the dataset's {role}_field to "
        "one of them (PUT /datasets/{name}/config)"
        if have
        else ""
    )
    return DecodeError(f"topic {m.topic!r}: no message has a value under {what}{hint}")


def _join(
    role: str,
    m: TopicMapping,
    streams: dict[str, Stream],
    info: dict[str, Any],
    collector: _Collector,
    fast: bool,
) -> list[str]:
    """Hold the role's joined topics onto its main topic's steps (winnow_client.join); the
    joined topics that hold no message."""
    parts, absent, said, notes = [], [], [], []
    for j in m.join:
        pending = [p for p in collector.pending.values() if p.channel.topic == j.topic]
        if not pending:
            absent.append(j.topic)
            continue
        s, how, _ = _stream(role, j, pending, fast)
        times = on_clock(s.log_time_ns, info.get("clock_offset_ns"))
        parts.append((j.topic, times, s.values, s.names, j.fill or DEFAULT_FILL[role]))
        said.append({k: how[k] for k in ("topic", "field", "schema", "rule", "names")})
        notes += [f"{j.topic}: {n}" for n in how["notes"] if n]
    main = streams[role]
    joined = join(main.log_time_ns, main.values, main.names, parts)
    streams[role] = dataclasses.replace(main, values=joined.values, names=tuple(joined.names))
    info["names"] = joined.names
    if parts and info.get("clock_offset_ns") is not None:
        notes.append(offset_note(info["clock"], info["clock_offset_ns"]))
    info["notes"] = [*info.get("notes", []), *notes, *joined.notes]
    info["joined"] = said
    return absent


def _drop(role: str, m: TopicMapping, streams: dict[str, Stream], info: dict[str, Any]) -> None:
    """Leave out the dimensions the dataset's config drops (winnow_client.layout.without)."""
    s = streams[role]
    values, names, gone = without(s.values, s.names, m.drop)
    if gone:
        streams[role] = dataclasses.replace(s, values=values, names=tuple(names))
        info["names"] = names
        info["notes"] = [
            *info.get("notes", []),
            f"left out by the dataset's {role}_drop: {', '.join(n[:40] for n in gone[:6])}",
        ]


def fit_layout(decoded: DecodedEpisode, role: str, wanted: tuple[str, ...] | None) -> None:
    """Read the role's stream in the dataset's dimension order `wanted` (winnow_client.layout):
    its columns reordered where it names the same dimensions in another order, or the
    mismatch kept in `decoded.mismatched` where it names others."""
    s = decoded.streams.get(role)
    if s is None or not wanted or role in decoded.missing:
        return
    values, names, f = arranged(s.values, s.names, wanted)
    info = decoded.decoding.setdefault(role, {})
    if f.mismatch is not None:
        decoded.mismatched[role] = f.mismatch
        return
    if f.reordered:
        decoded.streams[role] = dataclasses.replace(s, values=values, names=tuple(names))
        info["names"] = names
        info.setdefault("notes", []).append(
            "the dimensions are listed in another order than the dataset's: read in its "
            "order, by name"
        )


def decode_episode(
    path: Path,
    mapping: dict[str, TopicMapping],
    limits: Limits,
    *,
    fast: bool = True,
    cameras: CameraSampler | None = None,
    labels: Mapping[str, LabelTopic] | None = None,
) -> DecodedEpisode:
    """Decode only the mapped topics (and sample the camera topics `cameras` wants, and read
    the `labels` published on topics, in the same pass); any failure, from any library,
    becomes a DecodeError.

    `fast=False` forces the generic decoders (tests compare both paths).
    """
    collector = _Collector(mapping, cameras, labels)
    try:
        with open(path, "rb") as f:
            read_path = read_messages(f, limits, collector.wanted, collector.on_batch)
        streams: dict[str, Stream] = {}
        missing: list[str] = []
        paths: dict[str, str] = {}
        decoding: dict[str, dict[str, Any]] = {}
        missing_joined: dict[str, list[str]] = {}
        for role, m in mapping.items():
            parts = [p for p in collector.pending.values() if p.channel.topic == m.topic]
            if parts:
                streams[role], decoding[role], paths[role] = _stream(role, m, parts, fast)
                if m.join:
                    absent = _join(role, m, streams, decoding[role], collector, fast)
                    if absent:
                        missing_joined[role] = absent
                if m.drop:
                    _drop(role, m, streams, decoding[role])
            else:
                missing.append(role)
                decoding[role] = {"topic": m.topic, "field": m.field, "names": []}
                streams[role] = Stream(m.topic, np.empty(0, np.int64), np.empty((0, 0)))
    except DecodeError:
        raise
    except FormatError as exc:
        raise DecodeError(f"malformed MCAP: {exc}") from None
    except Exception as exc:
        raise DecodeError(f"cannot read MCAP: {type(exc).__name__}: {exc}") from None
    decoded = DecodedEpisode(streams, read_path, missing, paths, decoding, sorted(collector.seen))
    decoded.missing_joined = missing_joined
    decoded.labels = {
        label: _topic_label(label, ref, collector) for label, ref in (labels or {}).items()
    }
    for role, m in mapping.items():
        fit_layout(decoded, role, m.names)
    if cameras is not None:
        cameras.finish()
        decoded.cameras, decoded.cameras_not_scored = cameras.cameras, cameras.not_scored
    return decoded

"""Decode an episode's mapped topics into typed arrays: the adapter's public entry point."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from service.mcapio.fastpath import fixed_layout, json_channel
from service.mcapio.format import FormatError
from service.mcapio.reader import ChannelInfo, Limits, SchemaInfo, read_messages
from service.mcapio.values import to_floats


class DecodeError(Exception):
    """The one error the adapter raises: the file, topic and reason in plain words."""


@dataclass(frozen=True)
class TopicMapping:
    topic: str
    field: str | None = None


@dataclass(frozen=True)
class Stream:
    topic: str
    log_time_ns: npt.NDArray[np.int64]  # sorted ascending
    values: npt.NDArray[np.float64]  # shape (n, d)

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])


@dataclass
class DecodedEpisode:
    streams: dict[str, Stream]  # by role: "action", "observation"
    read_path: str  # "indexed" or "stream"
    missing: list[str] = field(default_factory=list)  # roles whose topic had no messages
    decoders: dict[str, str] = field(default_factory=dict)  # role -> "fast" or "generic"


Decoder = Callable[[bytes], Any]


def _json_decoder(data: bytes) -> Any:
    return json.loads(data)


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
class _Pending:
    channel: ChannelInfo
    schema: SchemaInfo | None
    times: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)


class _Collector:
    """Keeps the raw payloads of mapped channels; decoding happens per channel afterwards."""

    def __init__(self, mapping: dict[str, TopicMapping]) -> None:
        self.topics = {m.topic for m in mapping.values()}
        self.pending: dict[int, _Pending] = {}

    def wanted(self, channel: ChannelInfo) -> bool:
        return channel.topic in self.topics

    def on_message(
        self, channel: ChannelInfo, schema: SchemaInfo | None, log_time: int, payload: memoryview
    ) -> None:
        p = self.pending.get(channel.id)
        if p is None:
            p = self.pending[channel.id] = _Pending(channel, schema)
        p.times.append(log_time)
        p.payloads.append(bytes(payload))


def _decoder(p: _Pending) -> Decoder:
    try:
        return _make_decoder(p.channel, p.schema)
    except DecodeError:
        raise
    except Exception as exc:
        name = p.schema.name if p.schema else "?"
        raise DecodeError(
            f"topic {p.channel.topic!r}: schema {name!r} cannot be parsed: "
            f"{type(exc).__name__}: {exc}"
        ) from None


def _row_fn(p: _Pending, decoder: Decoder, selector: str | None) -> Callable[[bytes], list[float]]:
    topic = p.channel.topic

    def row(payload: bytes) -> list[float]:
        try:
            message = decoder(payload)
        except Exception as exc:
            raise DecodeError(
                f"topic {topic!r}: a message does not decode: {type(exc).__name__}: {exc}"
            ) from None
        try:
            return to_floats(message, selector)
        except (KeyError, IndexError, TypeError) as exc:
            raise DecodeError(f"topic {topic!r}, field {selector!r}: {exc}") from None

    return row


def _generic(p: _Pending, row: Callable[[bytes], list[float]]) -> npt.NDArray[np.float64]:
    rows = [row(payload) for payload in p.payloads]
    width = len(rows[0]) if rows else 0
    for i, r in enumerate(rows):
        if len(r) != width:
            raise DecodeError(
                f"topic {p.channel.topic!r}: message {i} has {len(r)} values, "
                f"earlier ones had {width}"
            )
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), width)


def _channel_values(
    p: _Pending, selector: str | None, fast: bool
) -> tuple[npt.NDArray[np.float64], str]:
    row = _row_fn(p, _decoder(p), selector)
    if fast:
        if p.channel.message_encoding == "json":
            values = json_channel(p.payloads, selector, row)
        else:
            values = fixed_layout(p.payloads, row)
        if values is not None:
            return values, "fast"
    return _generic(p, row), "generic"


def decode_episode(
    path: Path, mapping: dict[str, TopicMapping], limits: Limits, *, fast: bool = True
) -> DecodedEpisode:
    """Decode only the mapped topics; any failure, from any library, becomes a DecodeError.

    `fast=False` forces the generic decoders (tests compare both paths).
    """
    collector = _Collector(mapping)
    try:
        with open(path, "rb") as f:
            read_path = read_messages(f, limits, collector.wanted, collector.on_message)
        streams: dict[str, Stream] = {}
        missing: list[str] = []
        paths: dict[str, str] = {}
        for role, m in mapping.items():
            parts = [p for p in collector.pending.values() if p.channel.topic == m.topic]
            times_parts, value_parts = [], []
            for p in parts:
                values, how = _channel_values(p, m.field, fast)
                times_parts.append(np.asarray(p.times, dtype=np.int64))
                value_parts.append(values)
                paths[role] = how
            if len({v.shape[1] for v in value_parts}) > 1:
                raise DecodeError(f"topic {m.topic!r}: channels disagree on the vector width")
            times = np.concatenate(times_parts) if parts else np.empty(0, dtype=np.int64)
            values = np.concatenate(value_parts) if parts else np.empty((0, 0))
            order = np.argsort(times, kind="stable")
            streams[role] = Stream(m.topic, times[order], values[order])
            if not parts:
                missing.append(role)
    except DecodeError:
        raise
    except FormatError as exc:
        raise DecodeError(f"malformed MCAP: {exc}") from None
    except Exception as exc:
        raise DecodeError(f"cannot read MCAP: {type(exc).__name__}: {exc}") from None
    return DecodedEpisode(streams, read_path, missing, paths)

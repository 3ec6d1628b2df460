"""Decode an episode's mapped topics into typed arrays: the adapter's public entry point."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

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


class _Collector:
    def __init__(self, mapping: dict[str, TopicMapping]) -> None:
        self.by_topic: dict[str, list[tuple[str, str | None]]] = {}
        for role, m in mapping.items():
            self.by_topic.setdefault(m.topic, []).append((role, m.field))
        self.times: dict[str, list[int]] = {role: [] for role in mapping}
        self.rows: dict[str, list[list[float]]] = {role: [] for role in mapping}
        self.decoders: dict[int, Decoder] = {}

    def wanted(self, channel: ChannelInfo) -> bool:
        return channel.topic in self.by_topic

    def on_message(
        self, channel: ChannelInfo, schema: SchemaInfo | None, log_time: int, payload: memoryview
    ) -> None:
        decoder = self.decoders.get(channel.id)
        if decoder is None:
            try:
                decoder = _make_decoder(channel, schema)
            except DecodeError:
                raise
            except Exception as exc:
                name = schema.name if schema else "?"
                raise DecodeError(
                    f"topic {channel.topic!r}: schema {name!r} cannot be parsed: "
                    f"{type(exc).__name__}: {exc}"
                ) from None
            self.decoders[channel.id] = decoder
        try:
            message = decoder(bytes(payload))
        except Exception as exc:
            raise DecodeError(
                f"topic {channel.topic!r}: message at log_time {log_time} does not decode: "
                f"{type(exc).__name__}: {exc}"
            ) from None
        for role, selector in self.by_topic[channel.topic]:
            try:
                row = to_floats(message, selector)
            except (KeyError, IndexError, TypeError) as exc:
                raise DecodeError(f"topic {channel.topic!r}, field {selector!r}: {exc}") from None
            rows = self.rows[role]
            if rows and len(row) != len(rows[0]):
                raise DecodeError(
                    f"topic {channel.topic!r}: message {len(rows)} has {len(row)} values, "
                    f"earlier ones had {len(rows[0])}"
                )
            rows.append(row)
            self.times[role].append(log_time)


def decode_episode(path: Path, mapping: dict[str, TopicMapping], limits: Limits) -> DecodedEpisode:
    """Decode only the mapped topics; any failure, from any library, becomes a DecodeError."""
    collector = _Collector(mapping)
    try:
        with open(path, "rb") as f:
            read_path = read_messages(f, limits, collector.wanted, collector.on_message)
    except DecodeError:
        raise
    except FormatError as exc:
        raise DecodeError(f"malformed MCAP: {exc}") from None
    except Exception as exc:
        raise DecodeError(f"cannot read MCAP: {type(exc).__name__}: {exc}") from None
    streams: dict[str, Stream] = {}
    missing: list[str] = []
    for role, m in mapping.items():
        times = np.asarray(collector.times[role], dtype=np.int64)
        rows = collector.rows[role]
        width = len(rows[0]) if rows else 0
        values = np.asarray(rows, dtype=np.float64).reshape(len(rows), width)
        order = np.argsort(times, kind="stable")
        streams[role] = Stream(m.topic, times[order], values[order])
        if not rows:
            missing.append(role)
    return DecodedEpisode(streams, read_path, missing)

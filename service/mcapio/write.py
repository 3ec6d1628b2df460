"""Write episode MCAP files in every supported encoding (demo, tests and benchmarks use this).

Each episode has an action and an observation stream of float vectors; `extra_topics` adds
topics that scoring must ignore (a camera with an opaque schema, say).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import IO, Any

import numpy as np
import numpy.typing as npt

ENCODINGS = ("json", "ros2", "protobuf", "ros1")
COMPRESSIONS = ("none", "zstd", "lz4")


@dataclass
class ExtraTopic:
    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    payload: bytes
    every: int = 1  # one message per `every` action steps
    once_at_ns: int | None = None  # instead: a single message at this log time (static topics)


def _compression(name: str) -> Any:
    from mcap.writer import CompressionType

    return {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}[
        name
    ]


def _proto_class() -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    fdp = descriptor_pb2.FileDescriptorProto(name="winnow_vector.proto", package="winnow")
    msg = fdp.message_type.add(name="Vector")
    msg.field.add(
        name="data",
        number=1,
        type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
        label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED,
    )
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("winnow.Vector"))


def write_episode(
    out: IO[bytes],
    *,
    actions: npt.NDArray[np.float64],
    observations: npt.NDArray[np.float64] | None = None,
    times_ns: npt.NDArray[np.int64] | None = None,
    metadata: Mapping[str, str] | None = None,
    encoding: str = "json",
    compression: str = "zstd",
    action_topic: str = "/action",
    observation_topic: str = "/observation/state",
    extra_topics: Iterable[ExtraTopic] = (),
    chunk_size: int = 1 << 20,
    **writer_options: Any,
) -> None:
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}")
    from mcap.writer import Writer

    n = len(actions)
    if times_ns is None:
        times_ns = np.arange(n, dtype=np.int64) * 100_000_000  # 10 Hz
    streams = [(action_topic, actions)]
    if observations is not None:
        streams.append((observation_topic, observations))
    writer = Writer(
        out, chunk_size=chunk_size, compression=_compression(compression), **writer_options
    )
    writer.start(profile="ros2" if encoding == "ros2" else "", library="winnow")
    channels = [_register(writer, encoding, topic) for topic, _ in streams]
    extras = []
    for extra in extra_topics:
        sid = writer.register_schema(extra.schema_name, extra.schema_encoding, extra.schema_data)
        extras.append((extra, writer.register_channel(extra.topic, extra.message_encoding, sid)))
    proto = _proto_class() if encoding == "protobuf" else None
    for extra, cid in extras:
        if extra.once_at_ns is not None:
            writer.add_message(cid, extra.once_at_ns, extra.payload, extra.once_at_ns)
    for i in range(n):
        t = int(times_ns[i])
        for (_, data), channel in zip(streams, channels, strict=True):
            writer.add_message(channel, t, _payload(encoding, data[i], proto), t, sequence=i)
        for extra, cid in extras:
            if extra.once_at_ns is None and i % extra.every == 0:
                writer.add_message(cid, t, extra.payload, t, sequence=i)
    if metadata is not None:
        writer.add_metadata("episode", dict(metadata))
    writer.finish()  # type: ignore[no-untyped-call]


def _register(writer: Any, encoding: str, topic: str) -> int:
    if encoding == "json":
        schema = json.dumps(
            {
                "type": "object",
                "properties": {"data": {"type": "array", "items": {"type": "number"}}},
            }
        ).encode()
        sid = writer.register_schema("winnow.Vector", "jsonschema", schema)
        return int(writer.register_channel(topic, "json", sid))
    if encoding == "ros2":
        sid = writer.register_schema("winnow_msgs/msg/Vector", "ros2msg", b"float64[] data\n")
        return int(writer.register_channel(topic, "cdr", sid))
    if encoding == "ros1":
        sid = writer.register_schema("winnow_msgs/Vector", "ros1msg", b"float64[] data\n")
        return int(writer.register_channel(topic, "ros1", sid))
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    _proto_class().DESCRIPTOR.file.CopyToProto(fds.file.add())
    sid = writer.register_schema("winnow.Vector", "protobuf", fds.SerializeToString())
    return int(writer.register_channel(topic, "protobuf", sid))


def _payload(encoding: str, row: npt.NDArray[np.float64], proto: Any) -> bytes:
    values = [float(v) for v in row]
    if encoding == "json":
        # Written the way Python loggers write them (NaN, Infinity); null decodes as NaN too.
        return json.dumps({"data": values}).encode()
    if encoding == "ros2":
        # CDR, little endian: 4-byte encapsulation header, u32 length, aligned f64s.
        head = b"\x00\x01\x00\x00" + struct.pack("<I", len(values))
        pad = b"\x00" * 4  # f64 alignment is relative to the end of the encapsulation header
        return head + pad + struct.pack(f"<{len(values)}d", *values)
    if encoding == "ros1":
        return struct.pack(f"<I{len(values)}d", len(values), *values)
    return bytes(proto(data=values).SerializeToString())

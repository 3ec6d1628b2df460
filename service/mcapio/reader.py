"""Read the messages of selected topics from an MCAP file, with limits and CRC checks.

Two paths, one result:
- **indexed**: when the summary holds every channel and schema the chunk indexes mention, only
  the chunks that contain a wanted channel are read and decompressed (camera chunks are
  skipped, which is most of a real episode);
- **stream**: otherwise (no summary, no chunk indexes, or a summary without channel/schema
  copies, which the spec allows) the file is read front to back and the data-section CRC is
  checked on the way.

A file that ends before its Footer (a recorder that crashed; stored only where its upload
accepted that, service/ingest/scanner.py) is read front to back up to its last whole record:
`read_messages` then says "truncated", and `ReadSession.truncated_at` where the cut record
starts. The Python client reads such a file the same way (mcap's stream reader stops there).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

from service.mcapio.chunks import decompress
from service.mcapio.format import (
    FOOTER_LEN,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_SCHEMA,
    RECORD_PREFIX,
    FormatError,
    read_string,
    read_string_map,
)

MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed_size, uncompressed_crc
_PIECE = 1 << 20


@dataclass(frozen=True)
class Limits:
    max_chunk_bytes: int
    max_record_bytes: int


@dataclass(frozen=True)
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass
class Batch:
    """Messages of one channel from one chunk: payload i is data[starts[i]:stops[i]].

    The scan path fills lists; the index path numpy arrays.
    """

    data: bytes
    times: Any
    starts: Any
    stops: Any


# Called with each batch of messages on a wanted channel: (channel, its schema, batch).
OnMessage = Callable[[ChannelInfo, "SchemaInfo | None", Batch], None]
# Whether a channel's messages are wanted, from the channel and its schema (None if it has none).
Wanted = Callable[[ChannelInfo, "SchemaInfo | None"], bool]


def parse_schema(buf: memoryview) -> SchemaInfo:
    (sid,) = struct.unpack_from("<H", buf, 0)
    name, pos = read_string(buf, 2)
    encoding, pos = read_string(buf, pos)
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise FormatError(f"Schema {sid} data runs past its record")
    return SchemaInfo(sid, name, encoding, bytes(buf[pos : pos + n]))


def parse_channel(buf: memoryview) -> ChannelInfo:
    cid, schema_id = struct.unpack_from("<HH", buf, 0)
    topic, pos = read_string(buf, 4)
    encoding, pos = read_string(buf, pos)
    read_string_map(buf, pos)
    return ChannelInfo(cid, schema_id, topic, encoding)


def iter_records(buf: memoryview) -> Iterator[tuple[int, memoryview]]:
    pos, end = 0, len(buf)
    while pos < end:
        if pos + RECORD_PREFIX.size > end:
            raise FormatError("record header runs past the end of its chunk")
        op, length = RECORD_PREFIX.unpack_from(buf, pos)
        pos += RECORD_PREFIX.size
        if pos + length > end:
            raise FormatError(f"record {op:#04x} runs past the end of its chunk")
        yield op, buf[pos : pos + length]
        pos += length


class ReadSession:
    """State shared by both paths: known schemas/channels and the callback."""

    def __init__(self, limits: Limits, wanted: Wanted, on_message: OnMessage) -> None:
        self.limits = limits
        self.wanted = wanted
        self.on_message = on_message
        self.schemas: dict[int, SchemaInfo] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self._want: dict[int, bool] = {}
        self.truncated_at: int | None = None  # a file cut short: where its whole records end

    def record(self, op: int, body: memoryview) -> None:
        if op == OP_MESSAGE:
            if len(body) < MESSAGE_HEAD.size:
                raise FormatError("Message record is shorter than its fixed fields")
            cid, _seq, log_time, _pub = MESSAGE_HEAD.unpack_from(body, 0)
            want = self._want.get(cid)
            if want is None:
                channel = self.channels.get(cid)
                if channel is None:
                    raise FormatError(f"Message on channel {cid} before that Channel record")
                want = self._want[cid] = self.wanted(channel, self.schemas.get(channel.schema_id))
            if want:
                channel = self.channels[cid]
                payload = bytes(body)
                batch = Batch(payload, [log_time], [MESSAGE_HEAD.size], [len(payload)])
                self.on_message(channel, self.schemas.get(channel.schema_id), batch)
        elif op == OP_SCHEMA:
            schema = parse_schema(body)
            known = self.schemas.get(schema.id)
            if known is not None and known != schema:
                raise FormatError(f"schema id {schema.id} is declared twice, differently")
            self.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = parse_channel(body)
            seen = self.channels.get(channel.id)
            if seen is not None and seen != channel:
                # The spec makes ids unique per file; which definition would we believe?
                raise FormatError(
                    f"channel id {channel.id} is declared twice, for {seen.topic!r} and "
                    f"{channel.topic!r}"
                )
            self.channels[channel.id] = channel
            self._want.pop(channel.id, None)
        elif op == OP_CHUNK:
            self.chunk(body)

    def chunk(self, body: memoryview) -> None:
        self.records(self.decompress(body))

    def decompress(self, body: memoryview) -> bytes:
        if len(body) < _CHUNK_HEAD.size:
            raise FormatError("Chunk record is shorter than its fixed fields")
        _start, _end, size, crc = _CHUNK_HEAD.unpack_from(body, 0)
        compression, pos = read_string(body, _CHUNK_HEAD.size)
        (n,) = struct.unpack_from("<Q", body, pos)
        pos += 8
        if pos + n > len(body):
            raise FormatError("Chunk records run past the Chunk")
        return decompress(
            compression,
            bytes(body[pos : pos + n]),
            declared_size=size,
            declared_crc=crc,
            limit=self.limits.max_chunk_bytes,
        )

    def records(self, data: bytes) -> None:
        """The hot loop: thousands of records per chunk, so Message records are handled inline
        with local names and sliced straight out of `data`; the rest go through `record`."""
        unpack_prefix = RECORD_PREFIX.unpack_from
        unpack_message = MESSAGE_HEAD.unpack_from
        head, prefix = MESSAGE_HEAD.size, RECORD_PREFIX.size
        want, channels = self._want, self.channels
        batches: dict[int, Batch] = {}
        pos, end = 0, len(data)
        view = memoryview(data)
        while pos < end:
            if pos + prefix > end:
                raise FormatError("record header runs past the end of its chunk")
            op, length = unpack_prefix(data, pos)
            pos += prefix
            stop = pos + length
            if stop > end:
                raise FormatError(f"record {op:#04x} runs past the end of its chunk")
            if op == OP_MESSAGE:
                if length < head:
                    raise FormatError("Message record is shorter than its fixed fields")
                cid, _seq, log_time, _pub = unpack_message(data, pos)
                w = want.get(cid)
                if w is None:
                    channel = channels.get(cid)
                    if channel is None:
                        raise FormatError(f"Message on channel {cid} before that Channel record")
                    w = want[cid] = self.wanted(channel, self.schemas.get(channel.schema_id))
                if w:
                    batch = batches.get(cid)
                    if batch is None:
                        batch = batches[cid] = Batch(data, [], [], [])
                    batch.times.append(log_time)
                    batch.starts.append(pos + head)
                    batch.stops.append(stop)
            else:
                self.record(op, view[pos:stop])
            pos = stop
        for cid, batch in batches.items():
            channel = channels[cid]
            self.on_message(channel, self.schemas.get(channel.schema_id), batch)


def read_exact(f: BinaryIO, n: int, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise FormatError(f"file ends inside {what}")
    return data


def check_record_size(op: int, length: int, limits: Limits) -> None:
    if length > limits.max_record_bytes:
        raise FormatError(
            f"record {op:#04x} is {length} bytes; the limit is {limits.max_record_bytes} "
            "(WINNOW_MAX_RECORD_BYTES)"
        )


def _has_tail(f: BinaryIO) -> bool:
    """Whether the file ends with a Footer and the closing magic."""
    tail = RECORD_PREFIX.size + FOOTER_LEN + len(MAGIC)
    size = f.seek(0, 2)
    if size >= len(MAGIC) + tail:
        f.seek(size - tail)
        raw = f.read(tail)
        op, length = RECORD_PREFIX.unpack_from(raw, 0)
        return op == OP_FOOTER and length == FOOTER_LEN and raw[-len(MAGIC) :] == MAGIC
    return False


class _Cut(Exception):
    """The file ends inside the record that starts here."""

    def __init__(self, at: int) -> None:
        self.at = at


def read_stream(f: BinaryIO, session: ReadSession) -> None:
    whole = _has_tail(f)
    f.seek(0)
    if read_exact(f, len(MAGIC), "the magic") != MAGIC:
        raise FormatError("not an MCAP file: bad magic")
    if not whole:
        # Cut short: read up to the last whole record, and say where it ends.
        try:
            _records(f, session, cut_ok=True)
        except _Cut as cut:
            if cut.at <= len(MAGIC):
                raise FormatError("truncated MCAP: the file ends inside its Header") from None
            session.truncated_at = cut.at
        return
    _records(f, session, cut_ok=False)


def _records(f: BinaryIO, session: ReadSession, *, cut_ok: bool) -> None:
    crc = zlib.crc32(MAGIC)
    first = True

    def take(n: int, what: str, start: int) -> bytes:
        data = f.read(n)
        if len(data) != n:
            if cut_ok:
                raise _Cut(start)
            raise FormatError(f"file ends inside {what}")
        return data

    while True:
        start = f.tell()
        prefix = take(RECORD_PREFIX.size, "a record header", start)
        op, length = RECORD_PREFIX.unpack(prefix)
        if first and op != OP_HEADER:
            raise FormatError("the first record is not a Header")
        first = False
        if op == OP_DATA_END:
            body = take(length, "the DataEnd record", start)
            (declared,) = struct.unpack_from("<I", body, 0) if length >= 4 else (0,)
            if declared != 0 and declared != crc:
                raise FormatError("data section CRC mismatch: the file is corrupt")
            return
        if op == OP_FOOTER:  # a file without DataEnd: nothing left to read
            return
        crc = zlib.crc32(prefix, crc)
        if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK):
            check_record_size(op, length, session.limits)
            body = take(length, f"record {op:#04x}", start)
            crc = zlib.crc32(body, crc)
            session.record(op, memoryview(body))
        else:  # attachments, indexes, metadata: hashed for the CRC, never held whole
            left = length
            while left:
                piece = take(min(_PIECE, left), f"record {op:#04x}", start)
                crc = zlib.crc32(piece, crc)
                left -= len(piece)


def read_messages(
    f: BinaryIO,
    limits: Limits,
    wanted: Wanted,
    on_message: OnMessage,
    *,
    prefer_index: bool = True,
    between: tuple[int, int] | None = None,
) -> str:
    """Feed every message of a wanted channel to `on_message`; returns the path taken
    ("indexed", "stream", or "truncated" for a file cut short, read up to its cut).

    `between` (log times, ns) lets the indexed path skip chunks outside the span; messages
    outside it may still be fed (the stream path reads everything)."""
    from service.mcapio.indexed import read_indexed, read_summary

    session = ReadSession(limits, wanted, on_message)
    refs = read_summary(f, session) if prefer_index else None
    if refs is not None:
        read_indexed(f, session, refs, between)
        return "indexed"
    session = ReadSession(limits, wanted, on_message)
    read_stream(f, session)
    if session.truncated_at is not None:
        return "truncated"
    return "stream"

"""Read the messages of selected topics from an MCAP file, with limits and CRC checks.

Two paths, one result:
- **indexed**: when the summary holds every channel and schema the chunk indexes mention, only
  the chunks that contain a wanted channel are read and decompressed (camera chunks are
  skipped, which is most of a real episode);
- **stream**: otherwise (no summary, no chunk indexes, or a summary without channel/schema
  copies, which the spec allows) the file is read front to back and the data-section CRC is
  checked on the way.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np

from service.mcapio.chunks import decompress
from service.mcapio.format import (
    FOOTER_LEN,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_SCHEMA,
    RECORD_PREFIX,
    FormatError,
    read_string,
    read_string_map,
)

_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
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
Wanted = Callable[[ChannelInfo], bool]


def _parse_schema(buf: memoryview) -> SchemaInfo:
    (sid,) = struct.unpack_from("<H", buf, 0)
    name, pos = read_string(buf, 2)
    encoding, pos = read_string(buf, pos)
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise FormatError(f"Schema {sid} data runs past its record")
    return SchemaInfo(sid, name, encoding, bytes(buf[pos : pos + n]))


def _parse_channel(buf: memoryview) -> ChannelInfo:
    cid, schema_id = struct.unpack_from("<HH", buf, 0)
    topic, pos = read_string(buf, 4)
    encoding, pos = read_string(buf, pos)
    read_string_map(buf, pos)
    return ChannelInfo(cid, schema_id, topic, encoding)


def _iter_records(buf: memoryview) -> Iterator[tuple[int, memoryview]]:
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


class _Session:
    """State shared by both paths: known schemas/channels and the callback."""

    def __init__(self, limits: Limits, wanted: Wanted, on_message: OnMessage) -> None:
        self.limits = limits
        self.wanted = wanted
        self.on_message = on_message
        self.schemas: dict[int, SchemaInfo] = {}
        self.channels: dict[int, ChannelInfo] = {}
        self._want: dict[int, bool] = {}

    def record(self, op: int, body: memoryview) -> None:
        if op == OP_MESSAGE:
            if len(body) < _MESSAGE_HEAD.size:
                raise FormatError("Message record is shorter than its fixed fields")
            cid, _seq, log_time, _pub = _MESSAGE_HEAD.unpack_from(body, 0)
            want = self._want.get(cid)
            if want is None:
                channel = self.channels.get(cid)
                if channel is None:
                    raise FormatError(f"Message on channel {cid} before that Channel record")
                want = self._want[cid] = self.wanted(channel)
            if want:
                channel = self.channels[cid]
                payload = bytes(body)
                batch = Batch(payload, [log_time], [_MESSAGE_HEAD.size], [len(payload)])
                self.on_message(channel, self.schemas.get(channel.schema_id), batch)
        elif op == OP_SCHEMA:
            schema = _parse_schema(body)
            self.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = _parse_channel(body)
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
        unpack_message = _MESSAGE_HEAD.unpack_from
        head, prefix = _MESSAGE_HEAD.size, RECORD_PREFIX.size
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
                    w = want[cid] = self.wanted(channel)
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


def _read_exact(f: BinaryIO, n: int, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise FormatError(f"file ends inside {what}")
    return data


def _check_record_size(op: int, length: int, limits: Limits) -> None:
    if length > limits.max_record_bytes:
        raise FormatError(
            f"record {op:#04x} is {length} bytes; the limit is {limits.max_record_bytes} "
            "(WINNOW_MAX_RECORD_BYTES)"
        )


def _check_tail(f: BinaryIO) -> None:
    tail = RECORD_PREFIX.size + FOOTER_LEN + len(MAGIC)
    size = f.seek(0, 2)
    if size >= len(MAGIC) + tail:
        f.seek(size - tail)
        raw = f.read(tail)
        op, length = RECORD_PREFIX.unpack_from(raw, 0)
        if op == OP_FOOTER and length == FOOTER_LEN and raw[-len(MAGIC) :] == MAGIC:
            return
    raise FormatError("truncated MCAP: no Footer and closing magic at the end")


def read_stream(f: BinaryIO, session: _Session) -> None:
    _check_tail(f)
    f.seek(0)
    if _read_exact(f, len(MAGIC), "the magic") != MAGIC:
        raise FormatError("not an MCAP file: bad magic")
    crc = zlib.crc32(MAGIC)
    first = True
    while True:
        prefix = _read_exact(f, RECORD_PREFIX.size, "a record header")
        op, length = RECORD_PREFIX.unpack(prefix)
        if first and op != OP_HEADER:
            raise FormatError("the first record is not a Header")
        first = False
        if op == OP_DATA_END:
            body = _read_exact(f, length, "the DataEnd record")
            (declared,) = struct.unpack_from("<I", body, 0) if length >= 4 else (0,)
            if declared != 0 and declared != crc:
                raise FormatError("data section CRC mismatch: the file is corrupt")
            return
        if op == OP_FOOTER:  # a file without DataEnd: nothing left to read
            return
        crc = zlib.crc32(prefix, crc)
        if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK):
            _check_record_size(op, length, session.limits)
            body = _read_exact(f, length, f"record {op:#04x}")
            crc = zlib.crc32(body, crc)
            session.record(op, memoryview(body))
        else:  # attachments, indexes, metadata: hashed for the CRC, never held whole
            left = length
            while left:
                piece = _read_exact(f, min(_PIECE, left), f"record {op:#04x}")
                crc = zlib.crc32(piece, crc)
                left -= len(piece)


@dataclass(frozen=True)
class _ChunkRef:
    offset: int
    length: int
    channel_ids: frozenset[int]
    index_offsets: dict[int, int]  # channel id -> file offset of its MessageIndex record


def _read_summary(f: BinaryIO, session: _Session) -> list[_ChunkRef] | None:
    """Chunk references from the summary, or None when the indexed path cannot be trusted.

    The summary is optional and only an index: when it is missing, inconsistent or damaged,
    the stream path reads the data section itself and is the judge of whether the file is valid.
    """
    try:
        return _summary_refs(f, session)
    except (FormatError, struct.error):
        session.schemas.clear()
        session.channels.clear()
        return None


def _summary_refs(f: BinaryIO, session: _Session) -> list[_ChunkRef] | None:
    f.seek(0, 2)
    size = f.tell()
    tail = RECORD_PREFIX.size + FOOTER_LEN + len(MAGIC)
    if size < len(MAGIC) + tail:
        raise FormatError("file is too short to be MCAP")
    f.seek(size - tail)
    raw = f.read(tail)
    op, length = RECORD_PREFIX.unpack_from(raw, 0)
    if op != OP_FOOTER or length != FOOTER_LEN or raw[-len(MAGIC) :] != MAGIC:
        raise FormatError("truncated MCAP: no Footer and closing magic at the end")
    summary_start, _offsets_start, _crc = struct.unpack_from("<QQI", raw, RECORD_PREFIX.size)
    summary_end = size - tail
    if summary_start == 0:
        return None
    if not len(MAGIC) <= summary_start <= summary_end:
        raise FormatError("Footer points outside the file")
    _check_record_size(OP_CHUNK_INDEX, summary_end - summary_start, session.limits)
    f.seek(summary_start)
    summary = memoryview(_read_exact(f, summary_end - summary_start, "the summary"))
    refs: list[_ChunkRef] = []
    for op, body in _iter_records(summary):
        if op == OP_SCHEMA:
            schema = _parse_schema(body)
            session.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = _parse_channel(body)
            session.channels[channel.id] = channel
        elif op == OP_CHUNK_INDEX:
            refs.append(_parse_chunk_index(body))
    if not refs:
        return None
    size = f.seek(0, 2)
    for ref in refs:
        if ref.offset + ref.length > size:
            return None
        for cid in ref.channel_ids:
            known = session.channels.get(cid)
            if known is None or (known.schema_id and known.schema_id not in session.schemas):
                return None  # summary without channel/schema copies: stream instead
        if not ref.channel_ids:
            return None  # written without message indexes: cannot tell what a chunk holds
    return refs


def _parse_chunk_index(body: memoryview) -> _ChunkRef:
    # start u64, end u64, chunk_start_offset u64, chunk_length u64, then a map<u16,u64>.
    _s, _e, offset, length, map_len = struct.unpack_from("<QQQQI", body, 0)
    pos = 36
    offsets: dict[int, int] = {}
    for i in range(map_len // 10):
        cid, index_offset = struct.unpack_from("<HQ", body, pos + i * 10)
        offsets[cid] = index_offset
    return _ChunkRef(offset, length, frozenset(offsets), offsets)


_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


def _indexed_batch(f: BinaryIO, index_offset: int, cid: int, data: bytes) -> Batch | None:
    """The channel's messages in one decompressed chunk, located through its MessageIndex.

    Every entry is checked (opcode, channel id, bounds) in one vectorised pass; None means
    the index cannot be trusted and the chunk must be scanned record by record instead.
    """
    f.seek(index_offset)
    head = f.read(RECORD_PREFIX.size + 6)
    if len(head) < RECORD_PREFIX.size + 6:
        return None
    op, length = RECORD_PREFIX.unpack_from(head, 0)
    index_cid, n_bytes = struct.unpack_from("<HI", head, RECORD_PREFIX.size)
    if op != OP_MESSAGE_INDEX or index_cid != cid or n_bytes % 16 or n_bytes + 6 > length:
        return None
    entries = np.frombuffer(f.read(n_bytes), dtype=_INDEX_ENTRY)
    if entries.size * 16 != n_bytes:
        return None
    raw = np.frombuffer(data, dtype=np.uint8)
    offsets = entries["offset"].astype(np.int64)
    first = RECORD_PREFIX.size + _MESSAGE_HEAD.size
    if offsets.size and (offsets.min() < 0 or offsets.max() + first > raw.size):
        return None
    opcodes = raw[offsets]
    lengths = (raw[offsets[:, None] + np.arange(1, 9)].copy().view("<u8")[:, 0]).astype(np.int64)
    channel = raw[offsets[:, None] + np.arange(9, 11)].copy().view("<u2")[:, 0]
    stops = offsets + RECORD_PREFIX.size + lengths
    if (
        np.any(opcodes != OP_MESSAGE)
        or np.any(channel != cid)
        or np.any(lengths < _MESSAGE_HEAD.size)
        or (stops.size and stops.max() > raw.size)
    ):
        return None
    return Batch(data, entries["log_time"].astype(np.int64), offsets + first, stops)


def read_indexed(f: BinaryIO, session: _Session, refs: list[_ChunkRef]) -> None:
    wanted_ids = {cid for cid, ch in session.channels.items() if session.wanted(ch)}
    for ref in sorted(refs, key=lambda r: r.offset):
        if not (ref.channel_ids & wanted_ids):
            continue
        _check_record_size(OP_CHUNK, ref.length, session.limits)
        f.seek(ref.offset)
        raw = _read_exact(f, ref.length, "a chunk")
        op, length = RECORD_PREFIX.unpack_from(raw, 0)
        if op != OP_CHUNK or length != ref.length - RECORD_PREFIX.size:
            raise FormatError(f"chunk index points at offset {ref.offset}, which is no Chunk")
        data = session.decompress(memoryview(raw)[RECORD_PREFIX.size :])
        wanted_here = sorted(ref.channel_ids & wanted_ids)
        batches = [_indexed_batch(f, ref.index_offsets[cid], cid, data) for cid in wanted_here]
        if any(b is None for b in batches):
            session.records(data)  # the message index disagrees: scan the chunk instead
            continue
        for cid, batch in zip(wanted_here, batches, strict=True):
            channel = session.channels[cid]
            assert batch is not None
            session.on_message(channel, session.schemas.get(channel.schema_id), batch)


def read_messages(
    f: BinaryIO, limits: Limits, wanted: Wanted, on_message: OnMessage, *, prefer_index: bool = True
) -> str:
    """Feed every message of a wanted channel to `on_message`; returns the path taken."""
    session = _Session(limits, wanted, on_message)
    refs = _read_summary(f, session) if prefer_index else None
    if refs is not None:
        read_indexed(f, session, refs)
        return "indexed"
    read_stream(f, _Session(limits, wanted, on_message))
    return "stream"

"""The indexed path: use the summary's chunk and message indexes to read only what is wanted.

Only trusted when the summary holds every channel and schema the chunk indexes mention; any
inconsistency sends the caller back to the stream path (service/mcapio/reader.py).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from service.mcapio.format import (
    FOOTER_LEN,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_SCHEMA,
    RECORD_PREFIX,
    FormatError,
)
from service.mcapio.gather import rows_at
from service.mcapio.reader import (
    MESSAGE_HEAD,
    Batch,
    ReadSession,
    check_record_size,
    iter_records,
    parse_channel,
    parse_schema,
    read_exact,
)


@dataclass(frozen=True)
class _ChunkRef:
    offset: int
    length: int
    channel_ids: frozenset[int]
    index_offsets: dict[int, int]  # channel id -> file offset of its MessageIndex record
    start_ns: int = 0  # the log times its messages span
    end_ns: int = 2**64 - 1


def read_summary(f: BinaryIO, session: ReadSession) -> list[_ChunkRef] | None:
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


def _summary_refs(f: BinaryIO, session: ReadSession) -> list[_ChunkRef] | None:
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
    check_record_size(OP_CHUNK_INDEX, summary_end - summary_start, session.limits)
    f.seek(summary_start)
    summary = memoryview(read_exact(f, summary_end - summary_start, "the summary"))
    refs: list[_ChunkRef] = []
    for op, body in iter_records(summary):
        if op == OP_SCHEMA:
            schema = parse_schema(body)
            session.schemas[schema.id] = schema
        elif op == OP_CHANNEL:
            channel = parse_channel(body)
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
    start, end, offset, length, map_len = struct.unpack_from("<QQQQI", body, 0)
    pos = 36
    offsets: dict[int, int] = {}
    for i in range(map_len // 10):
        cid, index_offset = struct.unpack_from("<HQ", body, pos + i * 10)
        offsets[cid] = index_offset
    return _ChunkRef(offset, length, frozenset(offsets), offsets, start, end)


_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


# A record's opcode, length and (for a Message) channel id, packed as the file has them.
_HEAD = np.dtype([("op", "u1"), ("length", "<u8"), ("channel", "<u2")])


def _heads(
    data: bytes, raw: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64], npt.NDArray[np.uint16]]:
    """(opcode, length, channel id) of the records at `offsets` (each within `data`). Evenly
    spaced records (a recorder's steady stream) are read through a strided view, no copy."""
    if len(offsets) > 1:
        stride = int(offsets[1] - offsets[0])
        if stride >= _HEAD.itemsize and bool((np.diff(offsets) == stride).all()):
            heads = np.ndarray(
                (len(offsets),), _HEAD, buffer=data, offset=int(offsets[0]), strides=(stride,)
            )
            return heads["op"], heads["length"].astype(np.int64), heads["channel"]
    rows = np.ascontiguousarray(rows_at(raw, offsets, _HEAD.itemsize))
    heads = rows.view(_HEAD)[:, 0]
    return heads["op"], heads["length"].astype(np.int64), heads["channel"]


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
    first = RECORD_PREFIX.size + MESSAGE_HEAD.size
    if offsets.size and (offsets.min() < 0 or offsets.max() + first > raw.size):
        return None
    opcodes, lengths, channel = _heads(data, raw, offsets)
    stops = offsets + RECORD_PREFIX.size + lengths
    # One combined test: on arrays of a few thousand entries each call's overhead dominates.
    bad = (opcodes != OP_MESSAGE) | (channel != cid) | (lengths < MESSAGE_HEAD.size)
    if bad.any() or (stops.size and stops.max() > raw.size):
        return None
    return Batch(data, entries["log_time"].astype(np.int64), offsets + first, stops)


def read_indexed(
    f: BinaryIO,
    session: ReadSession,
    refs: list[_ChunkRef],
    between: tuple[int, int] | None = None,
) -> None:
    """Every chunk holding a wanted channel (and, with `between`, a message in that span of
    log times: the others are not even read)."""
    wanted_ids = {
        cid
        for cid, ch in session.channels.items()
        if session.wanted(ch, session.schemas.get(ch.schema_id))
    }
    for ref in sorted(refs, key=lambda r: r.offset):
        if not (ref.channel_ids & wanted_ids):
            continue
        if between is not None and (ref.end_ns < between[0] or ref.start_ns > between[1]):
            continue
        check_record_size(OP_CHUNK, ref.length, session.limits)
        f.seek(ref.offset)
        raw = read_exact(f, ref.length, "a chunk")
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

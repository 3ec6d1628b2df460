"""Streaming integrity checks of an MCAP file's records, for the upload scanner.

Every chunk is checked as its bytes arrive, whatever topics it holds: it is decompressed
incrementally (never more than its declared size, in pieces, so a decompression bomb costs no
memory), its CRC is compared when the writer set one (many write 0), its declared size is
compared with what its data holds, and the records inside are parsed — lengths, opcodes,
UTF-8 strings, and that every Channel names a known Schema and every Message a known Channel.
A chunk without a CRC is protected by that parse alone.

Message payloads are never held: only their 22-byte head is read.
"""

from __future__ import annotations

import struct
import zlib

import lz4.frame
import numpy as np
import numpy.typing as npt
import zstandard

from service.mcapio.format import (
    COMPRESSIONS,
    OP_CHANNEL,
    OP_MESSAGE,
    OP_SCHEMA,
    RECORD_PREFIX,
    FormatError,
)
from service.mcapio.reader import parse_channel, parse_schema

MESSAGE_HEAD = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64
_MESSAGE_START = struct.Struct("<BQH")
_PIECE = 1 << 18  # decompressed bytes handed on at a time
# A Message record's first 11 bytes: opcode, length and channel id. Records that repeat a
# pattern (a recorder's fixed-size messages, channels interleaved in a steady order) are
# compared 11 bytes at a time through a strided view, one numpy call per place in the pattern.
_START = _MESSAGE_START.size
_PROBE = 16  # records stepped over one by one before a pattern is looked for
_LONGEST_PATTERN = 8
_LEAST_REPEATS = 4  # fewer repeats than this left in the data: not worth the numpy calls
# Bytes stepped over one by one after a look that found no pattern: growing fourfold, within
# these.
_LEAST_GAP, _MOST_GAP = 16 << 10, 1 << 20


class References:
    """Schema and channel ids seen so far in the file, and the checks against them."""

    def __init__(self, max_record_bytes: int) -> None:
        self.max_record_bytes = max_record_bytes
        self.schemas: set[int] = set()
        self.channels: set[int] = set()

    def schema(self, body: bytes, where: str) -> None:
        try:
            info = parse_schema(memoryview(body))
        except (FormatError, struct.error) as exc:
            raise FormatError(f"{where}: Schema record does not parse: {exc}") from None
        self.schemas.add(info.id)

    def channel(self, body: bytes, where: str) -> None:
        try:
            info = parse_channel(memoryview(body))
        except (FormatError, struct.error) as exc:
            raise FormatError(f"{where}: Channel record does not parse: {exc}") from None
        if info.schema_id != 0 and info.schema_id not in self.schemas:
            raise FormatError(
                f"{where}: Channel {info.id} ({info.topic!r}) names Schema {info.schema_id}, "
                "which no earlier record defines"
            )
        self.channels.add(info.id)

    def message(self, head: bytes, where: str) -> None:
        (channel,) = struct.unpack_from("<H", head, 0)
        if channel not in self.channels:
            raise FormatError(
                f"{where}: a Message names Channel {channel}, which no earlier record defines"
            )


class RecordStream:
    """Parses the records of a chunk's (decompressed) data as it arrives, in bounded memory."""

    def __init__(self, refs: References, where: str) -> None:
        self.refs = refs
        self.where = where
        self._buf = bytearray()
        self._need = RECORD_PREFIX.size
        self._state = "prefix"  # prefix | body | head | skip
        self._opcode = 0
        self._rest = 0  # bytes of a message payload still to skip
        self._gap = 0  # bytes between two looks for a pattern (`_whole_messages`)
        self._plain = 0  # bytes still to step over before the next look

    def feed(self, data: bytes | memoryview) -> None:
        view = memoryview(data)
        pos, end = 0, len(view)
        while pos < end:
            if self._state == "prefix" and not self._buf:
                pos = self._whole_messages(view, pos, end)
                if pos >= end:
                    break
            if self._state == "skip":
                take = min(self._rest, end - pos)
                pos += take
                self._rest -= take
                if self._rest == 0:
                    self._expect_prefix()
                continue
            take = min(self._need - len(self._buf), end - pos)
            self._buf += view[pos : pos + take]
            pos += take
            if len(self._buf) == self._need:
                self._complete()

    def _whole_messages(self, view: memoryview, pos: int, end: int) -> int:
        """Step over complete Message records straight from the buffer (most of a chunk);
        return where the first record that needs the general path starts. A few records
        are stepped over one by one; where their starts repeat a pattern, the records after
        them are checked against it all at once (`_leap`). Where they do not (messages of
        varying sizes, as JSON's), ever more bytes go one by one before the next look."""
        while True:
            start, until = pos, min(end, pos + self._plain)
            pos = self._step(view, pos, end, until)
            self._plain = max(0, self._plain - (pos - start))
            if pos < until:
                return pos  # the data ended, or a record needs the general path
            seen: list[bytes] = []
            pos = self._probe(view, pos, end, seen)
            if len(seen) < _PROBE:
                return pos
            leapt = _leap(view, pos, end, seen)
            self._gap = 0 if leapt > pos else min(max(4 * self._gap, _LEAST_GAP), _MOST_GAP)
            self._plain = self._gap
            pos = leapt

    def _step(self, view: memoryview, pos: int, end: int, until: int) -> int:
        """Past the whole Message records of known channels that start before `until`."""
        unpack = _MESSAGE_START.unpack_from  # opcode, length and channel id in one call
        channels = self.refs.channels
        prefix = RECORD_PREFIX.size
        last = min(end - prefix - MESSAGE_HEAD, until - 1)
        while pos <= last:
            opcode, length, channel = unpack(view, pos)
            stop = pos + prefix + length
            if opcode != OP_MESSAGE or length < MESSAGE_HEAD or stop > end:
                break
            if channel not in channels:
                break  # the general path names the error
            pos = stop
        return pos

    def _probe(self, view: memoryview, pos: int, end: int, seen: list[bytes]) -> int:
        """`_step` over at most _PROBE records, adding the first 11 bytes of each to `seen`
        (a loop of its own: counting in `_step` would slow every record it steps over)."""
        unpack = _MESSAGE_START.unpack_from
        channels = self.refs.channels
        prefix = RECORD_PREFIX.size
        last = end - prefix - MESSAGE_HEAD
        while pos <= last and len(seen) < _PROBE:
            opcode, length, channel = unpack(view, pos)
            stop = pos + prefix + length
            if opcode != OP_MESSAGE or length < MESSAGE_HEAD or stop > end:
                break
            if channel not in channels:
                break
            seen.append(bytes(view[pos : pos + _START]))
            pos = stop
        return pos

    def finish(self) -> None:
        if self._state != "prefix" or self._buf:
            raise FormatError(f"{self.where}: the chunk's records end inside a record")

    def _expect_prefix(self) -> None:
        self._state, self._need = "prefix", RECORD_PREFIX.size
        self._buf.clear()

    def _complete(self) -> None:
        buf = bytes(self._buf)
        self._buf.clear()
        if self._state == "prefix":
            opcode, length = RECORD_PREFIX.unpack(buf)
            self._opcode = opcode
            if opcode == OP_MESSAGE:
                if length < MESSAGE_HEAD:
                    raise FormatError(f"{self.where}: a Message record of {length} bytes")
                self._state, self._need, self._rest = "head", MESSAGE_HEAD, length - MESSAGE_HEAD
            elif opcode in (OP_SCHEMA, OP_CHANNEL):
                if length > self.refs.max_record_bytes:
                    raise FormatError(
                        f"{self.where}: a record of {length} bytes; the limit is "
                        f"{self.refs.max_record_bytes} (WINNOW_MAX_RECORD_BYTES)"
                    )
                self._state, self._need = "body", length
                if length == 0:
                    self._complete()
            else:
                raise FormatError(
                    f"{self.where}: opcode {opcode:#04x} inside a chunk (only Schema, "
                    "Channel and Message records belong there)"
                )
        elif self._state == "head":
            self.refs.message(buf, self.where)
            if self._rest:
                self._state = "skip"
            else:
                self._expect_prefix()
        else:  # a whole Schema or Channel record
            if self._opcode == OP_SCHEMA:
                self.refs.schema(buf, self.where)
            else:
                self.refs.channel(buf, self.where)
            self._expect_prefix()


def _leap(view: memoryview, pos: int, end: int, seen: list[bytes]) -> int:
    """Past the records from `pos` on that go on repeating the shortest pattern in `seen`
    (the starts of the records just before `pos`, each already checked one by one): each
    start is compared byte for byte with the one a pattern's length earlier, so a record
    passes only with the opcode, length and channel of a record already checked. Returns
    `pos` unchanged where `seen` has no pattern or too few repeats would fit."""
    period = next((p for p in range(1, _LONGEST_PATTERN + 1) if seen[p:] == seen[:-p]), 0)
    if not period:
        return pos
    pattern = seen[-period:]
    sizes = [RECORD_PREFIX.size + int(_MESSAGE_START.unpack_from(head)[1]) for head in pattern]
    stride = sum(sizes)
    if (end - pos) // stride < _LEAST_REPEATS:
        return pos
    # The index of the first record from `pos` that breaks the pattern or does not fit.
    first_bad: int | None = None
    offset = 0
    for place, (head, size) in enumerate(zip(pattern, sizes, strict=True)):
        fits = (end - pos - offset - size) // stride + 1  # whole records at this place
        starts = np.ndarray(
            (fits,), f"V{_START}", buffer=view, offset=pos + offset, strides=(stride,)
        )
        same: npt.NDArray[np.bool_] = starts == np.void(head)
        repeats = fits if same.all() else int(same.argmin())
        index = repeats * period + place
        first_bad = index if first_bad is None else min(first_bad, index)
        offset += size
    assert first_bad is not None
    whole, part = divmod(first_bad, period)
    return pos + whole * stride + sum(sizes[:part])


class ChunkCheck:
    """One chunk's data, fed compressed as it arrives; `finish` when the chunk record ends."""

    def __init__(
        self,
        *,
        offset: int,
        compression: str,
        uncompressed_size: int,
        uncompressed_crc: int,
        limit: int,
        refs: References,
    ) -> None:
        self.where = f"chunk at offset {offset}"
        if compression not in COMPRESSIONS:
            raise FormatError(
                f"{self.where}: compression {compression!r} is not one the MCAP spec defines"
            )
        if uncompressed_size > limit:
            raise FormatError(
                f"{self.where} declares {uncompressed_size} uncompressed bytes; the limit is "
                f"{limit} (WINNOW_MAX_CHUNK_BYTES)"
            )
        self.declared_crc = uncompressed_crc
        # The decompressed side on its own (the decompressor writes to it), so that nothing
        # refers back to this object: a cycle kept each chunk's decompressor and its buffers
        # alive until the garbage collector ran, and every chunk decompressed into fresh
        # memory (a standard episode's check took 25 % longer).
        # (Nor does it keep a bound method of its own: that is a cycle too.)
        self._out = _Decompressed(self.where, uncompressed_size, RecordStream(refs, self.where))
        self._writer: zstandard.ZstdDecompressionWriter | None = None
        self._lz4: lz4.frame.LZ4FrameDecompressor | None = None
        if compression == "zstd":
            self._writer = zstandard.ZstdDecompressor().stream_writer(
                self._out, write_size=_PIECE, write_return_read=True
            )
        elif compression == "lz4":
            self._lz4 = lz4.frame.LZ4FrameDecompressor()

    @property
    def records(self) -> RecordStream:
        return self._out.records

    @property
    def size(self) -> int:
        return self._out.size

    def feed(self, data: bytes | memoryview) -> None:
        if self._writer is not None:
            self._zstd(self._writer, data)
        elif self._lz4 is not None:
            self._lz4_feed(self._lz4, data)
        else:
            self._out.write(data)

    def finish(self) -> None:
        out = self._out
        if out.size != out.declared:
            raise FormatError(
                f"{self.where}: its records are {out.size} bytes but it declares {out.declared}"
            )
        if self.declared_crc != 0 and out.crc != self.declared_crc:
            raise FormatError(f"{self.where}: CRC mismatch, the records are corrupt")
        out.records.finish()

    def _zstd(self, writer: zstandard.ZstdDecompressionWriter, data: bytes | memoryview) -> None:
        try:
            writer.write(data)
        except zstandard.ZstdError as exc:
            raise FormatError(f"{self.where}: zstd data does not decompress: {exc}") from None

    def _lz4_feed(self, lz: lz4.frame.LZ4FrameDecompressor, data: bytes | memoryview) -> None:
        try:
            out = lz.decompress(data, max_length=_PIECE)
            self._out.write(out)
            while not lz.needs_input and not lz.eof:
                out = lz.decompress(b"", max_length=_PIECE)
                if not out:
                    break
                self._out.write(out)
        except RuntimeError as exc:
            raise FormatError(f"{self.where}: lz4 data does not decompress: {exc}") from None


class _Decompressed:
    """A chunk's decompressed bytes as they come (the file-like object zstandard's stream
    writer writes to): counted against the declared size, CRC'd, and parsed as records."""

    def __init__(self, where: str, declared: int, records: RecordStream) -> None:
        self.where = where
        self.declared = declared
        self.records = records
        self.crc = 0
        self.size = 0

    def write(self, data: bytes | memoryview) -> int:
        self.size += len(data)
        if self.size > self.declared:
            raise FormatError(
                f"{self.where} holds more than its declared {self.declared} uncompressed bytes "
                "(a decompression bomb or a corrupt chunk)"
            )
        self.crc = zlib.crc32(data, self.crc)
        self.records.feed(data)
        return len(data)

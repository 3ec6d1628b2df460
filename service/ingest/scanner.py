"""An incremental check of an MCAP file over bytes as they arrive, in bounded memory.

It sees the upload once, front to back, and refuses a bad file at the first bad byte: wrong
magic, a first record that is not a Header, an invalid opcode, a body that ends before the
footer and closing magic, bytes after the closing magic — and, inside every chunk whatever
topics it holds, a wrong CRC, a declared size its data does not match, or records that do not
parse (service/mcapio/verify.py). The error names the offset. On the way it keeps the Header's
profile and every Metadata record (the `episode` one is the convention's labels).

Memory: one record prefix, the small records it parses (Schema, Channel, Metadata, each
bounded by its limit) and one piece of a chunk's decompressed data; message payloads and
attachments are never held.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from service.mcapio.format import (
    FOOTER_LEN,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    RECORD_PREFIX,
    FormatError,
    parse_header,
    parse_metadata,
    read_string,
)
from service.mcapio.verify import MESSAGE_HEAD, ChunkCheck, References

EPISODE_METADATA = "episode"
# Enough of an oversized Metadata record to read its name and say which one was too big.
_NAME_PEEK = 4 + 256

_MAGIC, _PREFIX, _CAPTURE, _SKIP, _TRAILER, _DONE = range(6)
_CHUNK_HEAD, _CHUNK_COMPRESSION, _CHUNK_RECORDS_LEN, _CHUNK_DATA = range(6, 10)
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
MAX_METADATA_RECORDS = 100  # kept whole; beyond that only their names


@dataclass
class ScanResult:
    profile: str = ""
    library: str = ""
    episode: dict[str, str] | None = None
    records: int = 0
    bytes_seen: int = 0
    chunks: int = 0
    metadata_names: list[str] = field(default_factory=list)
    # Every Metadata record, in file order: {"name": ..., "metadata": {key: value}}.
    metadata: list[dict[str, object]] = field(default_factory=list)
    # A file that ends before its Footer, accepted as such (`finish(accept_truncated=True)`):
    # where its whole records end, and whether its data section was complete (a DataEnd).
    truncated: Truncated | None = None


@dataclass(frozen=True)
class Truncated:
    whole_bytes: int  # the whole records end here; the rest is a record cut short
    size_bytes: int
    data_complete: bool  # cut after the DataEnd record: in the summary, no message lost

    def as_dict(self) -> dict[str, object]:
        return {
            "whole_bytes": self.whole_bytes,
            "size_bytes": self.size_bytes,
            "data_complete": self.data_complete,
        }


# What people send instead of MCAP, by its first bytes, and what to do about it.
_LOOKALIKES: tuple[tuple[bytes, str], ...] = (
    (
        b"\x89MCAP0\r\r\n",
        "an MCAP file whose line endings were rewritten (a text-mode transfer); send it as binary",
    ),
    (b"#ROSBAG", "a ROS 1 bag; convert it with `mcap convert in.bag out.mcap`"),
    (
        b"SQLite format 3",
        "a ROS 2 SQLite bag; convert it with `mcap convert` or record to "
        "MCAP with `ros2 bag record -s mcap`",
    ),
    (b"\x1f\x8b", "gzip-compressed; send the MCAP file itself (MCAP compresses its chunks)"),
    (b"PK\x03\x04", "a zip archive; send each episode's MCAP file"),
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"\x28\xb5\x2f\xfd", "zstd-compressed; send the MCAP file itself"),
)


def what_it_is(head: bytes) -> str:
    for prefix, text in _LOOKALIKES:
        if head.startswith(prefix[: len(head)]) and len(head) >= min(len(prefix), 2):
            return f" (it looks like {text})"
    if head[:1] in (b"{", b"["):
        return " (it looks like JSON text)"
    return ""


class McapScanner:
    def __init__(
        self,
        *,
        max_metadata_bytes: int,
        max_chunk_bytes: int = 256 << 20,
        max_record_bytes: int = 64 << 20,
    ) -> None:
        self._max_meta = max_metadata_bytes
        self._max_chunk = max_chunk_bytes
        self._refs = References(max_record_bytes)
        self._chunk: ChunkCheck | None = None
        self._chunk_at = 0
        self._chunk_head: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._state = _MAGIC
        self._need = len(MAGIC)
        self._buf = bytearray()
        self._opcode = 0
        self._length = 0
        self._skip_after_capture = 0
        self._whole = 0  # where the last whole record ends
        self._whole_records = 0
        self._data_end = False
        self.result = ScanResult()

    def feed(self, data: bytes | memoryview) -> None:
        view = memoryview(data)
        pos, end = 0, len(view)
        while pos < end:
            if self._state == _DONE:
                raise FormatError(
                    f"{end - pos} unexpected bytes after the closing magic at offset "
                    f"{self.result.bytes_seen}"
                )
            take = min(self._need, end - pos)
            if self._state == _CHUNK_DATA:
                assert self._chunk is not None
                self._chunk.feed(view[pos : pos + take])  # no copy: crc32 and parse read it
            elif self._state != _SKIP:
                self._buf += view[pos : pos + take]
            pos += take
            self._need -= take
            self.result.bytes_seen += take
            if self._need == 0:
                self._advance()

    def finish(self, *, accept_truncated: bool = False) -> ScanResult:
        """The verdict at the end of the body. A body that ends before the Footer is refused,
        unless `accept_truncated` (a recorder that crashed): then its whole records, when the
        Header is among them, are what the episode holds (`ScanResult.truncated`)."""
        if self._state == _DONE:
            return self.result
        if self.result.bytes_seen == 0:
            raise FormatError("empty body: expected an MCAP file")
        where = {
            _MAGIC: "inside the leading magic",
            _TRAILER: "inside the closing magic",
        }.get(self._state, "before the Footer record")
        cut = f"truncated MCAP: the body ends after {self.result.bytes_seen} bytes, {where}"
        if not accept_truncated:
            raise FormatError(
                f"{cut}; a recorder that crashed leaves such files: send it with "
                "?accept_truncated=true to score what its whole records hold"
            )
        if self._whole_records < 2:  # the Header and at least one more
            raise FormatError(f"{cut}, and no record after the Header is whole: nothing to score")
        self.result.truncated = Truncated(self._whole, self.result.bytes_seen, self._data_end)
        return self.result

    def _advance(self) -> None:
        # Zero-length bodies complete immediately, hence the loop.
        while self._need == 0 and self._state != _DONE:
            state, buf = self._state, bytes(self._buf)
            self._buf.clear()
            if state == _MAGIC:
                if buf != MAGIC:
                    raise FormatError(
                        "not an MCAP file: the first 8 bytes are not the MCAP magic"
                        + what_it_is(buf)
                    )
                self._expect_prefix()
            elif state == _PREFIX:
                self._on_prefix(buf)
            elif state == _CAPTURE:
                self._on_body(buf)
            elif state == _SKIP:
                self._expect_prefix()
            elif state in (_CHUNK_HEAD, _CHUNK_COMPRESSION, _CHUNK_RECORDS_LEN, _CHUNK_DATA):
                self._on_chunk(state, buf)
            elif state == _TRAILER:
                if buf != MAGIC:
                    raise FormatError("the Footer is not followed by the closing MCAP magic")
                self._state = _DONE

    def _expect_prefix(self) -> None:
        # Between records: everything up to here is whole.
        self._whole, self._whole_records = self.result.bytes_seen, self.result.records
        self._data_end = self._data_end or self._opcode == OP_DATA_END
        self._state, self._need = _PREFIX, RECORD_PREFIX.size

    def _on_prefix(self, buf: bytes) -> None:
        opcode, length = RECORD_PREFIX.unpack(buf)
        at = self.result.bytes_seen - RECORD_PREFIX.size
        if self.result.records == 0 and opcode != OP_HEADER:
            raise FormatError(
                f"the first record must be a Header (0x01), found opcode {opcode:#04x}"
            )
        if opcode == 0:
            raise FormatError(f"invalid opcode 0x00 at offset {at}")
        if opcode == OP_FOOTER and length != FOOTER_LEN:
            raise FormatError(f"Footer at offset {at} has length {length}, expected {FOOTER_LEN}")
        self.result.records += 1
        self._opcode, self._length = opcode, length
        if opcode in (OP_HEADER, OP_FOOTER, OP_METADATA):
            capture = length if length <= self._max_meta else min(length, _NAME_PEEK)
            self._skip_after_capture = length - capture
            self._state, self._need = _CAPTURE, capture
        elif opcode == OP_CHUNK:
            if length < _CHUNK_FIXED.size + 8:
                raise FormatError(f"chunk at offset {at}: a Chunk record of {length} bytes")
            self._chunk_at = at
            self._state, self._need = _CHUNK_HEAD, _CHUNK_FIXED.size
        elif opcode in (OP_SCHEMA, OP_CHANNEL):
            if length > self._refs.max_record_bytes:
                raise FormatError(
                    f"record at offset {at} is {length} bytes; the limit is "
                    f"{self._refs.max_record_bytes} (WINNOW_MAX_RECORD_BYTES)"
                )
            self._skip_after_capture = 0
            self._state, self._need = _CAPTURE, length
        elif opcode == OP_MESSAGE:
            if length < MESSAGE_HEAD:
                raise FormatError(f"Message record at offset {at} has {length} bytes")
            self._skip_after_capture = length - MESSAGE_HEAD
            self._state, self._need = _CAPTURE, MESSAGE_HEAD
        else:
            self._state, self._need = _SKIP, length

    def _on_chunk(self, state: int, buf: bytes) -> None:
        at = self._chunk_at
        where = f"chunk at offset {at}"
        if state == _CHUNK_HEAD:
            _start, _end, size, crc, name_len = _CHUNK_FIXED.unpack(buf)
            if _CHUNK_FIXED.size + name_len + 8 > self._length or name_len > 64:
                raise FormatError(f"{where}: its compression name runs past the record")
            self._chunk_head = (size, crc, name_len, 0)
            self._state, self._need = _CHUNK_COMPRESSION, name_len
        elif state == _CHUNK_COMPRESSION:
            size, crc, name_len, _ = self._chunk_head
            try:
                compression = buf.decode("utf-8")
            except UnicodeDecodeError:
                raise FormatError(f"{where}: its compression name is not UTF-8") from None
            self._chunk = ChunkCheck(
                offset=at,
                compression=compression,
                uncompressed_size=size,
                uncompressed_crc=crc,
                limit=self._max_chunk,
                refs=self._refs,
            )
            self._state, self._need = _CHUNK_RECORDS_LEN, 8
        elif state == _CHUNK_RECORDS_LEN:
            (records_len,) = struct.unpack("<Q", buf)
            name_len = self._chunk_head[2]
            if _CHUNK_FIXED.size + name_len + 8 + records_len != self._length:
                raise FormatError(
                    f"{where}: its records field says {records_len} bytes, which does not "
                    f"fit its record length of {self._length}"
                )
            self._state, self._need = _CHUNK_DATA, records_len
        else:  # the chunk's data has all arrived
            assert self._chunk is not None
            self._chunk.finish()
            self._chunk = None
            self.result.chunks += 1
            self._expect_prefix()

    def _on_body(self, buf: bytes) -> None:
        op, oversized = self._opcode, self._skip_after_capture > 0
        where = f"record at offset {self.result.bytes_seen - len(buf) - RECORD_PREFIX.size}"
        if op == OP_HEADER and not oversized:
            self.result.profile, self.result.library = parse_header(buf)
        elif op == OP_METADATA:
            self._on_metadata(buf, oversized)
        elif op == OP_SCHEMA:
            self._refs.schema(buf, where)
        elif op == OP_CHANNEL:
            self._refs.channel(buf, where)
        elif op == OP_MESSAGE:
            self._refs.message(buf, where)
        if op == OP_FOOTER:
            self._state, self._need = _TRAILER, len(MAGIC)
        elif oversized:
            self._state, self._need = _SKIP, self._skip_after_capture
            self._skip_after_capture = 0
        else:
            self._expect_prefix()

    def _on_metadata(self, buf: bytes, oversized: bool) -> None:
        if oversized:
            try:
                name, _ = read_string(buf, 0)
            except FormatError:
                name = "?"
            if name == EPISODE_METADATA:
                raise FormatError(
                    f"the '{EPISODE_METADATA}' Metadata record is {self._length} bytes; "
                    f"the limit is {self._max_meta} (WINNOW_MAX_METADATA_BYTES)"
                )
            self.result.metadata_names.append(name)
            return
        name, values = parse_metadata(buf)
        self.result.metadata_names.append(name)
        if len(self.result.metadata) < MAX_METADATA_RECORDS:
            self.result.metadata.append({"name": name, "metadata": values})
        if name == EPISODE_METADATA:
            if self.result.episode is not None:
                raise FormatError(f"more than one '{EPISODE_METADATA}' Metadata record")
            self.result.episode = values

"""An incremental check of MCAP framing over bytes as they arrive, in constant memory.

It sees the upload once, front to back, and refuses non-MCAP at the first bad byte: wrong
magic, a first record that is not a Header, an invalid opcode, a body that ends before the
footer and closing magic, bytes after the closing magic. On the way it keeps the Header's
profile and the `episode` Metadata record. Chunk contents are checked later, by the decoder.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from service.mcapio.format import (
    FOOTER_LEN,
    MAGIC,
    OP_FOOTER,
    OP_HEADER,
    OP_METADATA,
    RECORD_PREFIX,
    FormatError,
    parse_header,
    parse_metadata,
    read_string,
)

EPISODE_METADATA = "episode"
# Enough of an oversized Metadata record to read its name and say which one was too big.
_NAME_PEEK = 4 + 256

_MAGIC, _PREFIX, _CAPTURE, _SKIP, _TRAILER, _DONE = range(6)


@dataclass
class ScanResult:
    profile: str = ""
    library: str = ""
    episode: dict[str, str] | None = None
    records: int = 0
    bytes_seen: int = 0
    metadata_names: list[str] = field(default_factory=list)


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
    def __init__(self, *, max_metadata_bytes: int) -> None:
        self._max_meta = max_metadata_bytes
        self._state = _MAGIC
        self._need = len(MAGIC)
        self._buf = bytearray()
        self._opcode = 0
        self._length = 0
        self._skip_after_capture = 0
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
            if self._state != _SKIP:
                self._buf += view[pos : pos + take]
            pos += take
            self._need -= take
            self.result.bytes_seen += take
            if self._need == 0:
                self._advance()

    def finish(self) -> ScanResult:
        if self._state == _DONE:
            return self.result
        if self.result.bytes_seen == 0:
            raise FormatError("empty body: expected an MCAP file")
        where = {
            _MAGIC: "inside the leading magic",
            _TRAILER: "inside the closing magic",
        }.get(self._state, "before the Footer record")
        raise FormatError(
            f"truncated MCAP: the body ends after {self.result.bytes_seen} bytes, {where}"
        )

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
            elif state == _TRAILER:
                if buf != MAGIC:
                    raise FormatError("the Footer is not followed by the closing MCAP magic")
                self._state = _DONE

    def _expect_prefix(self) -> None:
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
        else:
            self._state, self._need = _SKIP, length

    def _on_body(self, buf: bytes) -> None:
        op, oversized = self._opcode, self._skip_after_capture > 0
        if op == OP_HEADER and not oversized:
            self.result.profile, self.result.library = parse_header(buf)
        elif op == OP_METADATA:
            self._on_metadata(buf, oversized)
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
        if name == EPISODE_METADATA:
            if self.result.episode is not None:
                raise FormatError(f"more than one '{EPISODE_METADATA}' Metadata record")
            self.result.episode = values

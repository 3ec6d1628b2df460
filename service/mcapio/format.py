"""Constants and small parsers of the MCAP container format (https://mcap.dev/spec)."""

from __future__ import annotations

import struct

MAGIC = b"\x89MCAP0\r\n"
RECORD_PREFIX = struct.Struct("<BQ")  # opcode u8, content length u64

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

FOOTER_LEN = 20  # summary_start u64, summary_offset_start u64, summary_crc u32

# The compressions the spec defines for chunks; anything else is refused.
COMPRESSIONS = ("", "zstd", "lz4")


class FormatError(ValueError):
    """The bytes are not a well-formed MCAP file; the message says where and why."""


def read_string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    if pos + 4 > len(buf):
        raise FormatError("string length runs past the record")
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise FormatError("string runs past the record")
    try:
        return bytes(buf[pos : pos + n]).decode("utf-8"), pos + n
    except UnicodeDecodeError as exc:
        raise FormatError(f"string is not UTF-8: {exc}") from None


def read_string_map(buf: bytes | memoryview, pos: int) -> tuple[dict[str, str], int]:
    if pos + 4 > len(buf):
        raise FormatError("map length runs past the record")
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    end = pos + n
    if end > len(buf):
        raise FormatError("map runs past the record")
    out: dict[str, str] = {}
    while pos < end:
        key, pos = read_string(buf, pos)
        value, pos = read_string(buf, pos)
        out[key] = value
    if pos != end:
        raise FormatError("map entries overrun their declared length")
    return out, pos


def parse_metadata(content: bytes | memoryview) -> tuple[str, dict[str, str]]:
    name, pos = read_string(content, 0)
    values, _ = read_string_map(content, pos)
    return name, values


def parse_header(content: bytes | memoryview) -> tuple[str, str]:
    profile, pos = read_string(content, 0)
    library, _ = read_string(content, pos)
    return profile, library

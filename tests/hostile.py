"""Hostile MCAP files, built from valid ones: each case says what Winnow must do with it.

`refused`: a 4xx at upload, nothing stored. `failed`: accepted (the framing is fine), then the
worker marks the episode failed with a reason containing `why`, and keeps it for curators.
`scored`: odd but legal; scored normally.
"""

from __future__ import annotations

import gzip
import io
import random
import struct
from collections.abc import Callable
from dataclasses import dataclass

import lz4.frame
import numpy as np
import zstandard

from service.mcapio.format import MAGIC
from service.mcapio.write import write_episode
from tests.factory import episode_bytes


@dataclass(frozen=True)
class Case:
    name: str
    data: bytes
    expect: str  # refused | failed | scored
    why: str = ""  # a substring of the error message


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of every record between the magics."""
    out = []
    pos = len(MAGIC)
    while pos + 9 <= len(data) - len(MAGIC):
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, pos + 9 + length))
        pos += 9 + length
    return out


def replace_record(data: bytes, index: int, op: int, body: bytes) -> bytes:
    _, start, end = records(data)[index]
    return data[:start] + struct.pack("<BQ", op, len(body)) + body + data[end:]


def first(data: bytes, opcode: int) -> int:
    return next(i for i, (op, _, _) in enumerate(records(data)) if op == opcode)


def body_of(data: bytes, index: int) -> bytes:
    _, start, end = records(data)[index]
    return data[start + 9 : end]


def chunk_parts(body: bytes) -> tuple[bytes, str, bytes]:
    """(start/end/size/crc head, compression, compressed records) of a Chunk body."""
    head = body[:28]
    (n,) = struct.unpack_from("<I", body, 28)
    compression = body[32 : 32 + n].decode()
    return head, compression, body[32 + n + 8 :]


def chunk(head: bytes, compression: str, payload: bytes) -> bytes:
    c = compression.encode()
    return head + struct.pack("<I", len(c)) + c + struct.pack("<Q", len(payload)) + payload


def rewrite_first_chunk(data: bytes, mutate: Callable[[bytes], bytes]) -> bytes:
    i = first(data, 0x06)
    return replace_record(data, i, 0x06, mutate(body_of(data, i)))


def _declared(head: bytes, size: int, crc: int = 0) -> bytes:
    return head[:16] + struct.pack("<QI", size, crc)


def zstd_bomb() -> bytes:
    """A ~70 KiB zstd frame that inflates to 2 GiB, in a chunk that says 100 bytes."""
    zeros = bytes(64 << 20)
    out = io.BytesIO()
    with zstandard.ZstdCompressor(level=1).stream_writer(out, closefd=False) as w:
        for _ in range(32):
            w.write(zeros)
    base = episode_bytes(10, compression="zstd", repeat_channels=False)
    return rewrite_first_chunk(
        base, lambda b: chunk(_declared(chunk_parts(b)[0], 100), "zstd", out.getvalue())
    )


def lz4_bomb() -> bytes:
    """An lz4 frame with no content size that inflates to 1 GiB."""
    zeros = bytes(64 << 20)
    c = lz4.frame.LZ4FrameCompressor(content_checksum=False)
    payload = c.begin() + b"".join(c.compress(zeros) for _ in range(16)) + c.flush()
    base = episode_bytes(10, compression="lz4", repeat_channels=False)
    return rewrite_first_chunk(
        base, lambda b: chunk(_declared(chunk_parts(b)[0], 100), "lz4", payload)
    )


def declared_huge() -> bytes:
    base = episode_bytes(10, compression="zstd", repeat_channels=False)
    return rewrite_first_chunk(
        base, lambda b: chunk(_declared(chunk_parts(b)[0], 1 << 62), "zstd", chunk_parts(b)[2])
    )


def record_length_near_2_63() -> bytes:
    base = episode_bytes(10)
    _, start, _ = records(base)[1]
    return base[:start] + struct.pack("<BQ", 0x04, (1 << 63) - 5) + base[start + 9 :]


def bad_crc() -> bytes:
    base = episode_bytes(10, compression="none", repeat_channels=False)

    def flip(body: bytes) -> bytes:
        head, compression, payload = chunk_parts(body)
        return chunk(head, compression, payload[:-1] + bytes([payload[-1] ^ 0xFF]))

    return rewrite_first_chunk(base, flip)


def no_crc() -> bytes:
    """CRC 0 means "not computed" in the spec: legal."""
    base = episode_bytes(10, compression="zstd", repeat_channels=False)

    def zero(body: bytes) -> bytes:
        head, compression, payload = chunk_parts(body)
        return chunk(head[:24] + struct.pack("<I", 0), compression, payload)

    return rewrite_first_chunk(base, zero)


def unknown_compression() -> bytes:
    base = episode_bytes(10, compression="none", repeat_channels=False)
    return rewrite_first_chunk(
        base, lambda b: chunk(chunk_parts(b)[0], "brotli", chunk_parts(b)[2])
    )


def _raw_file(recs: list[tuple[int, bytes]], metadata: dict[str, str]) -> bytes:
    def s(x: str) -> bytes:
        return struct.pack("<I", len(x.encode())) + x.encode()

    def m(d: dict[str, str]) -> bytes:
        inner = b"".join(s(k) + s(v) for k, v in d.items())
        return struct.pack("<I", len(inner)) + inner

    out = bytearray(MAGIC)
    out += struct.pack("<BQ", 0x01, len(s("") + s("hostile"))) + s("") + s("hostile")
    for op, body in recs:
        out += struct.pack("<BQ", op, len(body)) + body
    meta = s("episode") + m(metadata)
    out += struct.pack("<BQ", 0x0C, len(meta)) + meta
    out += struct.pack("<BQ", 0x0F, 4) + struct.pack("<I", 0)
    out += struct.pack("<BQ", 0x02, 20) + struct.pack("<QQI", 0, 0, 0)
    out += MAGIC
    return bytes(out)


def _channel(cid: int, topic: str, encoding: str = "json") -> tuple[int, bytes]:
    def s(x: str) -> bytes:
        return struct.pack("<I", len(x.encode())) + x.encode()

    return 0x04, struct.pack("<HH", cid, 0) + s(topic) + s(encoding) + struct.pack("<I", 0)


def _message(cid: int, seq: int, t: int, payload: bytes) -> tuple[int, bytes]:
    return 0x05, struct.pack("<HIQQ", cid, seq, t, t) + payload


def _json_actions(cid: int, n: int) -> list[tuple[int, bytes]]:
    return [
        _message(cid, i, i * 10_000_000, f'{{"data": [{np.sin(i / 10):.6f}, 0.5]}}'.encode())
        for i in range(n)
    ]


META = {"dataset": "hostile", "task": "survive", "success": "true"}


def conflicting_channels() -> bytes:
    return _raw_file(
        [_channel(1, "/action"), _channel(1, "/observation/state"), *_json_actions(1, 30)], META
    )


def undeclared_channel() -> bytes:
    return _raw_file([_channel(1, "/action"), *_json_actions(7, 30)], META)


def unknown_encoding() -> bytes:
    return _raw_file([_channel(1, "/action", "cbor"), *_json_actions(1, 30)], META)


def tiny_messages(n: int) -> bytes:
    buf = io.BytesIO()
    t = (np.arange(n, dtype=np.int64) * 1_000_000).astype(np.int64)
    write_episode(
        buf,
        actions=np.sin(np.arange(n) / 1000.0)[:, None],
        times_ns=t,
        encoding="ros2",
        compression="zstd",
        chunk_size=4 << 20,
        metadata=META,
    )
    return buf.getvalue()


def flipped(seed: int) -> bytes:
    data = bytearray(episode_bytes(60, compression="zstd"))
    rng = random.Random(seed)
    for _ in range(8):
        data[rng.randrange(len(MAGIC), len(data) - len(MAGIC))] ^= 1 << rng.randrange(8)
    return bytes(data)


def corpus() -> list[Case]:
    valid = episode_bytes(40, metadata=META)
    return [
        Case("zstd bomb, declared size lies", zstd_bomb(), "refused", "decompression bomb"),
        Case("lz4 bomb", lz4_bomb(), "refused", "decompression bomb"),
        Case("declared 2^62 uncompressed bytes", declared_huge(), "refused", "limit"),
        Case("record length near 2^63", record_length_near_2_63(), "refused"),
        Case("chunk CRC wrong", bad_crc(), "refused", "CRC"),
        Case("chunk CRC absent (0)", no_crc(), "scored"),
        Case("unknown compression", unknown_compression(), "refused", "spec defines"),
        Case("two channels share an id", conflicting_channels(), "failed", "channel"),
        Case("message on an undeclared channel", undeclared_channel(), "refused", "Channel"),
        Case("unknown message encoding", unknown_encoding(), "failed", "encoding"),
        Case("truncated", valid[: len(valid) // 2], "refused"),
        Case("trailing garbage", valid + b"garbage!" * 4, "refused"),
        Case("gzip of a valid file", gzip.compress(valid), "refused", "gzip"),
        Case("PNG", b"\x89PNG\r\n\x1a\n" + bytes(200), "refused", "PNG"),
        Case("ROS 1 bag", b"#ROSBAG V2.0\n" + bytes(200), "refused", "ROS 1 bag"),
        Case(
            "CRLF-mangled text transfer",
            valid.replace(b"\n", b"\r\n"),
            "refused",
            "line endings",
        ),
        Case("empty body", b"", "refused"),
        Case("200,000 tiny messages", tiny_messages(200_000), "scored"),
    ]

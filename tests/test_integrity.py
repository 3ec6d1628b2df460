"""Whole-file integrity at upload: a corrupt chunk is refused even when it holds only topics no
dataset maps (a camera), with the chunk's offset, and nothing is stored."""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import pytest
import zstandard

from service.db.engine import reading
from service.db.models import Episode
from tests import hostile
from tests.conftest import Live

OCTET = {"Content-Type": "application/octet-stream"}
# A wrist camera's topic: frames no dataset maps, each bigger than a chunk.
CAMERA_TOPIC = "/camera/wrist"
CAMERA_SCHEMA = (
    "sensor_msgs/msg/CompressedImage",
    b"std_msgs/Header header\nstring format\nuint8[] data\n",
)
CAMERA_FRAME = b"\x00\x01\x00\x00" + bytes(3000)


def _with_camera(compression: str) -> bytes:
    """An episode whose camera frames come first, each in a chunk of its own (small chunks,
    big frames), as a recorder that buffers cameras separately writes them."""
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    kind = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD}[compression]
    w = Writer(buf, chunk_size=2048, compression=kind)
    w.start(profile="", library="test")
    cam_schema = w.register_schema(CAMERA_SCHEMA[0], "ros2msg", CAMERA_SCHEMA[1])
    cam = w.register_channel(CAMERA_TOPIC, "cdr", cam_schema)
    act_schema = w.register_schema("winnow.Vector", "jsonschema", b"{}")
    act = w.register_channel("/action", "json", act_schema)
    for i in range(6):
        w.add_message(cam, i * 100_000_000, CAMERA_FRAME, i * 100_000_000, sequence=i)
    rng = np.random.default_rng(0)
    for i, row in enumerate(rng.normal(size=(60, 7))):
        payload = json.dumps({"data": row.tolist()}).encode()
        w.add_message(act, i * 100_000_000, payload, i * 100_000_000, sequence=i)
    w.add_metadata("episode", {"dataset": "cam", "task": "pick up the cup"})
    w.finish()
    return buf.getvalue()


def _camera_only_chunk(data: bytes) -> int:
    """Index (in hostile.records) of a chunk whose messages are all on the camera channel."""
    from mcap.reader import make_reader

    reader = make_reader(io.BytesIO(data))
    summary = reader.get_summary()
    assert summary is not None
    camera = next(c.id for c in summary.channels.values() if c.topic == CAMERA_TOPIC)
    starts = {
        ci.chunk_start_offset
        for ci in summary.chunk_indexes
        if set(ci.message_index_offsets) == {camera}
    }
    for i, (op, start, _end) in enumerate(hostile.records(data)):
        if op == 0x06 and start in starts:
            return i
    raise AssertionError("no camera-only chunk")


def _mutate(data: bytes, index: int, change: Callable[[bytes, str, bytes], bytes]) -> bytes:
    body = hostile.body_of(data, index)
    head, compression, payload = hostile.chunk_parts(body)
    return hostile.replace_record(data, index, 0x06, change(head, compression, payload))


def _wrong_crc(head: bytes, compression: str, payload: bytes) -> bytes:
    (crc,) = struct.unpack_from("<I", head, 24)
    return hostile.chunk(head[:24] + struct.pack("<I", crc ^ 0xFFFF), compression, payload)


def _flipped_payload_byte(head: bytes, compression: str, payload: bytes) -> bytes:
    raw = (
        bytearray(zstandard.ZstdDecompressor().decompress(payload))
        if compression == "zstd"
        else bytearray(payload)
    )
    raw[len(raw) // 2] ^= 0x40  # inside a frame: only the CRC can tell
    out = zstandard.ZstdCompressor().compress(bytes(raw)) if compression == "zstd" else bytes(raw)
    return hostile.chunk(head, compression, out)


def _size_disagrees(head: bytes, compression: str, payload: bytes) -> bytes:
    (size,) = struct.unpack_from("<Q", head, 16)
    return hostile.chunk(hostile._declared(head, size + 7, 0), compression, payload)


def _bad_opcode_no_crc(head: bytes, compression: str, payload: bytes) -> bytes:
    raw = bytearray(payload)
    raw[0] = 0x42  # the first record inside the chunk; without a CRC only the parse sees it
    return hostile.chunk(hostile._declared(head, len(raw), 0), compression, bytes(raw))


def _record_overruns_no_crc(head: bytes, compression: str, payload: bytes) -> bytes:
    raw = bytearray(payload)
    (length,) = struct.unpack_from("<Q", raw, 1)
    struct.pack_into("<Q", raw, 1, length + 10_000)
    return hostile.chunk(hostile._declared(head, len(raw), 0), compression, bytes(raw))


def _episodes(live: Live) -> int:
    with reading(live.runtime.factory) as s:
        return s.query(Episode).count()


@pytest.mark.parametrize(
    ("compression", "change", "why"),
    [
        ("zstd", _wrong_crc, "CRC mismatch"),
        ("none", _wrong_crc, "CRC mismatch"),
        ("zstd", _flipped_payload_byte, "CRC mismatch"),
        ("none", _flipped_payload_byte, "CRC mismatch"),
        ("none", _size_disagrees, "declares"),
        ("none", _bad_opcode_no_crc, "opcode 0x42"),
        ("none", _record_overruns_no_crc, "end inside a record"),
    ],
)
def test_a_corrupt_unmapped_chunk_is_refused_with_its_offset(
    live: Live,
    api: httpx.Client,
    compression: str,
    change: Callable[[bytes, str, bytes], bytes],
    why: str,
) -> None:
    good = _with_camera(compression)
    index = _camera_only_chunk(good)
    offset = hostile.records(good)[index][1]
    bad = _mutate(good, index, change)
    r = api.post("/episodes", content=bad, headers=OCTET)
    assert r.status_code == 400, r.text
    message = r.json()["error"]["message"]
    assert why in message and f"offset {offset}" in message, message
    assert _episodes(live) == 0
    # The intact file is accepted and scored: the camera chunks pass the same checks.
    r = api.post("/episodes", content=good, headers=OCTET)
    assert r.status_code == 202, r.text
    live.drain()
    assert api.get(f"/episodes/{r.json()['id']}").json()["status"] == "scored"


def test_crc_zero_chunks_are_accepted(live: Live, api: httpx.Client) -> None:
    good = _with_camera("none")
    index = _camera_only_chunk(good)

    def no_crc(head: bytes, compression: str, payload: bytes) -> bytes:
        return hostile.chunk(hostile._declared(head, len(payload), 0), compression, payload)

    data = _mutate(good, index, no_crc)
    assert zlib.crc32(data) != zlib.crc32(good)
    r = api.post("/episodes", content=data, headers=OCTET)
    assert r.status_code == 202, r.text


def _message_deep_in_the_chunk(change: Callable[[bytearray, int], None]) -> Callable[..., bytes]:
    """A chunk with no CRC (only the parse protects it) whose 301st Message is changed by
    `change(records, its start)`: far inside the steady run of a recorder's fixed-size
    messages, which the upload check compares many at a time."""

    def mutate(head: bytes, compression: str, payload: bytes) -> bytes:
        raw = bytearray(zstandard.ZstdDecompressor().decompress(payload))
        pos, seen = 0, 0
        while True:
            op, length = struct.unpack_from("<BQ", raw, pos)
            if op == 0x05:
                if seen == 300:
                    break
                seen += 1
            pos += 9 + length
        change(raw, pos)
        out = zstandard.ZstdCompressor().compress(bytes(raw))
        return hostile.chunk(hostile._declared(head, len(raw), 0), compression, out)

    return mutate


def _unknown_channel(raw: bytearray, pos: int) -> None:
    struct.pack_into("<H", raw, pos + 9, 9)


def _not_a_message(raw: bytearray, pos: int) -> None:
    raw[pos] = 0x42


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (_unknown_channel, "a Message names Channel 9, which no earlier record defines"),
        (
            _not_a_message,
            "opcode 0x42 inside a chunk (only Schema, Channel and Message records belong there)",
        ),
    ],
)
def test_a_wrong_message_deep_in_a_ros2_chunk_is_refused(
    live: Live, api: httpx.Client, change: Callable[[bytearray, int], None], why: str
) -> None:
    from tests.factory import episode_bytes

    good = episode_bytes(400, encoding="ros2", metadata={"dataset": "d", "task": "pick"})
    index = hostile.first(good, 0x06)
    offset = hostile.records(good)[index][1]
    bad = _mutate(good, index, _message_deep_in_the_chunk(change))
    r = api.post("/episodes", content=bad, headers=OCTET)
    assert r.status_code == 400, r.text
    assert r.json()["error"]["message"] == f"chunk at offset {offset}: {why}"
    assert _episodes(live) == 0


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_each_chunks_decompressor_is_freed_when_the_chunk_ends(
    compression: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No reference cycle keeps a chunk's check (and its decompressor's buffers) alive until
    the garbage collector runs: with one, every chunk of every upload decompressed into fresh
    memory, ~20 % of the check's time. With the collector off, what a cycle holds stays
    alive; weak references to each check's parts tell (no gc.collect(), which costs seconds
    in a test process whose heap holds the whole suite's objects)."""
    import gc
    import weakref

    from mcap.writer import CompressionType, Writer

    from service.ingest.scanner import McapScanner
    from service.mcapio import verify

    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=4096, compression=kind[compression])
    w.start(profile="", library="test")
    sid = w.register_schema("raw", "jsonschema", b"{}")
    cid = w.register_channel("/a", "json", sid)
    for i in range(1000):
        w.add_message(cid, log_time=i, publish_time=i, data=json.dumps({"x": i}).encode())
    w.finish()
    data = buf.getvalue()
    parts: list[weakref.ref[object]] = []
    made = verify.ChunkCheck.__init__

    def watched(self: verify.ChunkCheck, **kwargs: Any) -> None:
        made(self, **kwargs)
        parts.extend(weakref.ref(o) for o in (self, self._out, self._out.records))

    monkeypatch.setattr(verify.ChunkCheck, "__init__", watched)
    gc.disable()
    try:
        scanner = McapScanner(max_metadata_bytes=1 << 20)
        for i in range(0, len(data), 1000):
            scanner.feed(data[i : i + 1000])
        chunks = scanner.finish().chunks
        del scanner
        left = [type(o).__name__ for o in (ref() for ref in parts) if o is not None]
    finally:
        gc.enable()
    assert chunks > 3 and len(parts) == 3 * chunks
    assert not left, f"reference cycles left behind: {left}"

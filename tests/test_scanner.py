"""The upload-time framing check, fed in pieces of every size."""

from __future__ import annotations

import io

import pytest
from mcap.writer import Writer

from service.ingest.scanner import McapScanner
from service.mcapio.format import FormatError
from tests.factory import episode_bytes


def scan(data: bytes, piece: int = 1 << 16, max_metadata: int = 1 << 20) -> McapScanner:
    s = McapScanner(max_metadata_bytes=max_metadata)
    for i in range(0, len(data), piece):
        s.feed(data[i : i + piece])
    s.finish()
    return s


@pytest.mark.parametrize("piece", [1, 7, 4096, 1 << 30])
def test_piece_size_does_not_matter(piece: int) -> None:
    data = episode_bytes(20, metadata={"dataset": "d", "success": "true"}, encoding="ros2")
    result = scan(data, piece).result
    assert result.episode == {"dataset": "d", "success": "true"}
    assert result.profile == "ros2" and result.bytes_seen == len(data)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda d: b"PK\x03\x04" + d[4:], "not an MCAP file"),
        (lambda d: d[:-3], "truncated"),
        (lambda d: d[: len(d) // 2], "truncated"),
        (lambda d: d + b"\x00", "after the closing magic"),
        (lambda d: d[:8] + b"\x05" + d[9:], "first record must be a Header"),
        (lambda d: b"", "empty body"),
    ],
)
def test_refusals(mutate: object, message: str) -> None:
    data = mutate(episode_bytes(10))  # type: ignore[operator]
    with pytest.raises(FormatError, match=message):
        scan(data)


def test_bad_magic_is_refused_on_the_first_piece() -> None:
    s = McapScanner(max_metadata_bytes=1024)
    with pytest.raises(FormatError, match="magic"):
        s.feed(b"GIF89a\x00\x00")


def _with_metadata(name: str, size: int, count: int = 1) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    for _ in range(count):
        w.add_metadata(name, {"dataset": "d", "blob": "x" * size})
    w.finish()
    return buf.getvalue()


def test_oversized_episode_metadata_is_refused_other_metadata_skipped() -> None:
    with pytest.raises(FormatError, match="'episode' Metadata record is"):
        scan(_with_metadata("episode", 5000), max_metadata=1000)
    result = scan(_with_metadata("calibration", 5000), max_metadata=1000).result
    assert result.episode is None and result.metadata_names == ["calibration"]


def test_two_episode_records_are_ambiguous() -> None:
    with pytest.raises(FormatError, match="more than one"):
        scan(_with_metadata("episode", 1, count=2))

"""The mcap adapter: every encoding and compression, unmapped topics, damaged files, limits."""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader

from service.mcapio.decode import DecodeError, TopicMapping, decode_episode
from service.mcapio.format import MAGIC
from service.mcapio.reader import Limits
from service.mcapio.write import COMPRESSIONS, ENCODINGS, write_episode
from tests.factory import UNPARSEABLE_CAMERA, actions, episode_bytes

LIMITS = Limits(max_chunk_bytes=64 << 20, max_record_bytes=64 << 20)
DEFAULT = {"action": TopicMapping("/action"), "observation": TopicMapping("/observation/state")}


def _file(tmp_path: Path, data: bytes) -> Path:
    path = tmp_path / "episode.mcap"
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("compression", COMPRESSIONS)
@pytest.mark.parametrize("encoding", ENCODINGS)
def test_every_encoding_and_compression_decodes(
    tmp_path: Path, encoding: str, compression: str
) -> None:
    data = episode_bytes(
        30, encoding=encoding, compression=compression, extra_topics=[UNPARSEABLE_CAMERA]
    )
    decoded = decode_episode(_file(tmp_path, data), DEFAULT, LIMITS)
    expected = actions(30)
    assert decoded.read_path == "indexed"
    np.testing.assert_allclose(decoded.streams["action"].values, expected)
    np.testing.assert_allclose(decoded.streams["observation"].values, expected[:, :3] * 2)
    times = decoded.streams["action"].log_time_ns
    assert times.dtype == np.int64 and times[0] == 0 and times[-1] == 29 * 100_000_000


def test_unmapped_topic_with_unparseable_schema_is_never_decoded(tmp_path: Path) -> None:
    data = episode_bytes(20, encoding="ros2", extra_topics=[UNPARSEABLE_CAMERA])
    decoded = decode_episode(_file(tmp_path, data), DEFAULT, LIMITS)
    assert len(decoded.streams["action"]) == 20
    # The same topic, when mapped, fails with one clear error naming it.
    mapped = {"action": TopicMapping("/camera/rgb")}
    with pytest.raises(DecodeError, match="/camera/rgb"):
        decode_episode(_file(tmp_path, data), mapped, LIMITS)


def test_summary_without_channel_copies_falls_back_to_streaming(tmp_path: Path) -> None:
    data = episode_bytes(25, encoding="ros2", repeat_channels=False, repeat_schemas=False)
    # The library's indexed reader cannot read this valid file ...
    with pytest.raises(KeyError):
        list(make_reader(io.BytesIO(data)).iter_messages())
    # ... ours notices the summary is incomplete and streams instead.
    decoded = decode_episode(_file(tmp_path, data), DEFAULT, LIMITS)
    assert decoded.read_path == "stream"
    np.testing.assert_allclose(decoded.streams["action"].values, actions(25))


@pytest.mark.parametrize(
    "options", [{"use_chunking": False}, {"use_summary_offsets": False, "use_statistics": False}]
)
def test_unchunked_and_minimal_summary_files(tmp_path: Path, options: dict[str, Any]) -> None:
    data = episode_bytes(15, encoding="json", **options)
    decoded = decode_episode(_file(tmp_path, data), DEFAULT, LIMITS)
    assert len(decoded.streams["action"]) == 15


def test_a_truncated_file_is_read_up_to_its_last_whole_record(tmp_path: Path) -> None:
    # Stored only where its upload accepted it (tests/test_truncated.py).
    data = episode_bytes(200, encoding="protobuf", chunk_size=2048)
    half = decode_episode(_file(tmp_path, data[: len(data) // 2]), DEFAULT, LIMITS)
    assert half.read_path == "truncated" and 0 < len(half.streams["action"]) < 200
    whole = decode_episode(_file(tmp_path, data), DEFAULT, LIMITS)
    n = len(half.streams["action"])
    np.testing.assert_array_equal(half.streams["action"].values, whole.streams["action"].values[:n])
    # Cut in the closing magic: every record is whole, nothing is lost.
    last = decode_episode(_file(tmp_path, data[:-1]), DEFAULT, LIMITS)
    assert last.read_path == "stream" and len(last.streams["action"]) == 200
    with pytest.raises(DecodeError, match="ends inside its Header"):
        decode_episode(_file(tmp_path, data[:20]), DEFAULT, LIMITS)


def test_stream_path_refuses_a_truncated_body_with_intact_tail(tmp_path: Path) -> None:
    data = episode_bytes(50, repeat_channels=False)
    damaged = data[: len(data) // 2] + data[-37:]  # footer and magic survive, the middle does not
    with pytest.raises(DecodeError):
        decode_episode(_file(tmp_path, damaged), DEFAULT, LIMITS)


def test_field_selector_picks_one_field(tmp_path: Path) -> None:
    data = episode_bytes(10, encoding="ros2")
    mapping = {"action": TopicMapping("/action", "data")}
    decoded = decode_episode(_file(tmp_path, data), mapping, LIMITS)
    assert decoded.streams["action"].values.shape == (10, 7)
    with pytest.raises(DecodeError, match="no field 'position'"):
        decode_episode(
            _file(tmp_path, data), {"action": TopicMapping("/action", "position")}, LIMITS
        )


def test_missing_topic_is_reported_not_fatal(tmp_path: Path) -> None:
    data = episode_bytes(10)
    mapping = {"action": TopicMapping("/joint_commands")}
    decoded = decode_episode(_file(tmp_path, data), mapping, LIMITS)
    assert decoded.missing == ["action"] and len(decoded.streams["action"]) == 0


def _rewrite_first_chunk(data: bytes, mutate: Callable[[bytes], bytes]) -> bytes:
    """Find the first Chunk record and let `mutate` rebuild its body."""
    pos = len(MAGIC)
    while True:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            body = data[pos + 9 : pos + 9 + length]
            new = mutate(body)
            return data[:pos] + struct.pack("<BQ", op, len(new)) + new + data[pos + 9 + length :]
        pos += 9 + length


def _chunk_parts(body: bytes) -> tuple[bytes, str, bytes]:
    head = body[:28]
    (n,) = struct.unpack_from("<I", body, 28)
    compression = body[32 : 32 + n].decode()
    records = body[32 + n + 8 :]
    return head, compression, records


def _chunk(head: bytes, compression: str, records: bytes) -> bytes:
    c = compression.encode()
    return head + struct.pack("<I", len(c)) + c + struct.pack("<Q", len(records)) + records


def test_chunk_that_inflates_past_the_limit_is_refused(tmp_path: Path) -> None:
    data = episode_bytes(10, compression="zstd", repeat_channels=False)

    def bomb(body: bytes) -> bytes:
        head, _, _ = _chunk_parts(body)
        payload = zstandard.ZstdCompressor().compress(b"\x00" * (8 << 20))
        # Lie: declare a small size, so only the cap stops the inflation.
        lying = head[:16] + struct.pack("<QI", 100, 0)
        return _chunk(lying, "zstd", payload)

    with pytest.raises(DecodeError, match="limit"):
        decode_episode(
            _file(tmp_path, _rewrite_first_chunk(data, bomb)), DEFAULT, Limits(1 << 20, 64 << 20)
        )


def test_unknown_compression_and_bad_crc_are_refused(tmp_path: Path) -> None:
    data = episode_bytes(10, compression="none", repeat_channels=False)

    def brotli(body: bytes) -> bytes:
        head, _, records = _chunk_parts(body)
        return _chunk(head, "brotli", records)

    with pytest.raises(DecodeError, match="not one the MCAP spec defines"):
        decode_episode(_file(tmp_path, _rewrite_first_chunk(data, brotli)), DEFAULT, LIMITS)

    def flip(body: bytes) -> bytes:
        head, compression, records = _chunk_parts(body)
        corrupted = records[:-1] + bytes([records[-1] ^ 0xFF])
        return _chunk(head, compression, corrupted)

    with pytest.raises(DecodeError, match="CRC"):
        decode_episode(_file(tmp_path, _rewrite_first_chunk(data, flip)), DEFAULT, LIMITS)


def test_changing_vector_width_is_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()
    a = actions(6)
    from mcap.writer import Writer

    w = Writer(buf)
    w.start()
    sid = w.register_schema("v", "jsonschema", b"{}")
    cid = w.register_channel("/action", "json", sid)
    for i, width in enumerate((7, 7, 6)):
        w.add_message(cid, i, json.dumps({"data": a[i, :width].tolist()}).encode(), i)
    w.finish()
    with pytest.raises(DecodeError, match="6 values, earlier ones had 7"):
        decode_episode(_file(tmp_path, buf.getvalue()), DEFAULT, LIMITS)


def test_json_nan_is_kept_as_nan(tmp_path: Path) -> None:
    a = actions(5)
    a[2, 1] = np.nan
    buf = io.BytesIO()
    write_episode(buf, actions=a, encoding="json")
    decoded = decode_episode(_file(tmp_path, buf.getvalue()), DEFAULT, LIMITS)
    assert decoded.streams["action"].values.shape == (5, 7)
    assert np.isnan(decoded.streams["action"].values[2, 1])

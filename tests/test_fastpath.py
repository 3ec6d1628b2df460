"""The fast decoding paths give exactly the generic decoder's arrays, or step aside."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer
from mcap_ros2.writer import Writer as Ros2Writer

from service.mcapio.decode import TopicMapping, decode_episode
from service.mcapio.reader import Limits
from service.mcapio.write import COMPRESSIONS, ENCODINGS, write_episode

LIMITS = Limits(64 << 20, 64 << 20)
DEFAULT = {"action": TopicMapping("/action"), "observation": TopicMapping("/observation/state")}


def _both(path: Path, mapping: dict[str, TopicMapping] = DEFAULT) -> tuple[object, object]:
    return decode_episode(path, mapping, LIMITS), decode_episode(path, mapping, LIMITS, fast=False)


def _same(fast: object, generic: object) -> None:
    for role, s in generic.streams.items():  # type: ignore[attr-defined]
        f = fast.streams[role]  # type: ignore[attr-defined]
        np.testing.assert_array_equal(f.values, s.values)
        np.testing.assert_array_equal(f.log_time_ns, s.log_time_ns)


@pytest.mark.parametrize("compression", COMPRESSIONS)
@pytest.mark.parametrize("encoding", ENCODINGS)
def test_fast_equals_generic_on_every_encoding(
    tmp_path: Path, encoding: str, compression: str
) -> None:
    rng = np.random.default_rng(4)
    actions = rng.normal(size=(300, 7))
    actions[[3, 100], [1, 6]] = np.nan
    actions[50] = 0.0  # zeros make offsets ambiguous in one message, not across a sample
    path = tmp_path / "e.mcap"
    with open(path, "wb") as f:
        write_episode(
            f,
            actions=actions,
            observations=rng.normal(size=(300, 14)),
            encoding=encoding,
            compression=compression,
        )
    fast, generic = _both(path)
    _same(fast, generic)
    assert fast.decoders == {"action": "fast", "observation": "fast"}  # type: ignore[attr-defined]
    assert generic.decoders == {"action": "generic", "observation": "generic"}  # type: ignore[attr-defined]


JOINT_STATE = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat32[] velocity\n"
    "float64[] effort\nbool enabled\n"
    "================================================================================\n"
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    "================================================================================\n"
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)


def _joint_states(path: Path, n: int, *, ragged: bool = False, named: bool = True) -> None:
    rng = np.random.default_rng(7)
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        for i in range(n):
            dof = 6 + (i % 2 if ragged else 0)
            w.write_message(
                "/joint_states",
                schema,
                {
                    "header": {"stamp": {"sec": i, "nanosec": 0}, "frame_id": "base"},
                    "name": [f"j{k}" for k in range(dof)] if named else [],
                    "position": rng.normal(size=dof).tolist(),
                    "velocity": np.float32(rng.normal(size=dof)).tolist(),
                    "effort": [0.0] * dof,
                    "enabled": True,
                },
                log_time=i * 20_000_000,
            )
        w.finish()


def test_ros2_joint_state_with_selector_float32_and_constant_fields(tmp_path: Path) -> None:
    path = tmp_path / "js.mcap"
    _joint_states(path, 200)
    for field in ("position", "velocity", None):
        mapping = {"observation": TopicMapping("/joint_states", field)}
        fast, generic = _both(path, mapping)
        _same(fast, generic)
    # Without a selector a JointState is its position (a well-known default), which the
    # fixed-layout path reads as fast as an explicit selector.
    assert fast.decoders == {"observation": "fast"}  # type: ignore[attr-defined]
    assert fast.streams["observation"].values.shape[1] == 6  # type: ignore[attr-defined]
    assert fast.streams["observation"].names == tuple(f"j{k}" for k in range(6))  # type: ignore[attr-defined]
    fast_pos, _ = _both(path, {"observation": TopicMapping("/joint_states", "position")})
    assert fast_pos.decoders == {"observation": "fast"}  # type: ignore[attr-defined]


def test_messages_of_one_width_laid_out_differently_are_not_read_through_one_layout(
    tmp_path: Path,
) -> None:
    """A longer string before a shorter list gives some messages the width of the others: a
    layout found on a sample would read them at the wrong offsets. The bytes before the
    values differ, so the generic decoder reads them and refuses the ragged vectors, as it
    does without the fast path (JointState names in another order: test_real_messages.py)."""
    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef("pkg/msg/Odd", "string label\nfloat64[] data\n")
        for i in range(300):
            odd = i in (101, 102, 103)
            msg = (
                {"label": "x" * 8, "data": [1.0, 2.0]}
                if odd
                else {"label": "", "data": [float(i), 0.5, -1.0]}
            )
            w.write_message("/odd", schema, msg, log_time=i * 10**7)
        w.finish()
    from service.mcapio.decode import DecodeError

    for fast in (True, False):
        with pytest.raises(DecodeError, match="message 101 has 2 values, earlier ones had 3"):
            decode_episode(path, {"action": TopicMapping("/odd")}, LIMITS, fast=fast)


def test_varying_message_sizes_are_refused_with_the_message_named(tmp_path: Path) -> None:
    # Joint states without joint names: nothing says which value is which.
    path = tmp_path / "ragged.mcap"
    _joint_states(path, 40, ragged=True, named=False)
    mapping = {"observation": TopicMapping("/joint_states", "position")}
    from service.mcapio.decode import DecodeError

    with pytest.raises(DecodeError, match="message 1 has 7 values, earlier ones had 6"):
        decode_episode(path, mapping, LIMITS)
    # With names, the joints are read by name (tests/test_real_messages.py has more).
    _joint_states(path, 40, ragged=True)
    got = decode_episode(path, mapping, LIMITS)
    assert got.streams["observation"].names == tuple(f"j{k}" for k in range(7))
    assert len(got.streams["observation"]) == 20  # the messages of the larger set
    assert "2 different joint sets" in got.decoding["observation"]["notes"][0]


def _json_fast(path: Path, payloads: list[bytes]) -> Any:
    """Write `payloads` as JSON messages on /action; decode them on the fast path, which must
    agree with the generic one."""
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    cid = w.register_channel("/action", "json", w.register_schema("s", "jsonschema", b"{}"))
    for i, payload in enumerate(payloads):
        w.add_message(cid, i * 10**7, payload, i * 10**7)
    w.finish()
    path.write_bytes(buf.getvalue())
    fast, generic = _both(path, {"action": TopicMapping("/action")})
    _same(fast, generic)
    assert fast.decoders == {"action": "fast"}  # type: ignore[attr-defined]
    return fast


def test_json_with_nested_fields_nulls_and_bools(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    payloads = []
    for i in range(100):
        msg = {
            "header": {"seq": i},
            "arm": {"joints": rng.normal(size=6).tolist(), "speed": 1},
            "gripper": bool(i % 2),
            "label": "x",
            "torque": None if i == 5 else 0.5,
        }
        payloads.append(json.dumps(msg).encode())
    fast = _json_fast(tmp_path / "j.mcap", payloads)
    assert fast.streams["action"].values.shape == (100, 9)
    assert np.isnan(fast.streams["action"].values[5, 8])


@pytest.mark.parametrize(
    "odd",
    [
        "NaN",  # a literal the standard library accepts and strict JSON does not
        "Infinity",
        "123456789012345678901234567890",  # past 64 bits: orjson reads it as a float
    ],
)
def test_json_the_fast_parser_refuses_or_reads_otherwise_decodes_as_the_generic_path(
    tmp_path: Path, odd: str
) -> None:
    """orjson refuses some text that `json` (and so the generic path) reads; such a channel
    still decodes on the fast path, through `json.loads`, to the generic arrays."""
    payloads = [
        f'{{"data": [{odd if i == 7 else repr(i * 0.1)}, {i}]}}'.encode() for i in range(50)
    ]
    values = _json_fast(tmp_path / "odd.mcap", payloads).streams["action"].values
    assert values[7, 0] == float(json.loads(odd)) or np.isnan(values[7, 0])
    assert values[8].tolist() == [0.8, 8.0]


def test_a_layout_found_once_is_reused_and_a_wrong_one_is_found_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker decodes file after file of one schema: the second file reuses the first's
    layout (no search), still checked against the generic decoder; a remembered layout that
    does not fit (here: every offset moved by 8 bytes) is searched for again."""
    from service.mcapio import fastpath

    monkeypatch.setattr(fastpath, "_LAYOUTS_SEEN", {})
    searches: list[int] = []
    find = fastpath._find_layout

    def counting(*args: object) -> object:
        searches.append(1)
        return find(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(fastpath, "_find_layout", counting)
    paths = []
    for seed in range(2):
        path = tmp_path / f"{seed}.mcap"
        _joint_states(path, 40 + seed)  # different message counts, one layout
        paths.append(path)
    mapping = {"observation": TopicMapping("/joint_states", "position")}
    for path in paths:
        fast, generic = _both(path, mapping)
        _same(fast, generic)
        assert fast.decoders == {"observation": "fast"}  # type: ignore[attr-defined]
    assert len(searches) == 1 and len(fastpath._LAYOUTS_SEEN) == 1
    ((key, layout),) = fastpath._LAYOUTS_SEEN.items()
    fastpath._LAYOUTS_SEEN[key] = tuple((offset + 8, dt, size) for offset, dt, size in layout)
    fast, generic = _both(paths[0], mapping)
    _same(fast, generic)
    assert fast.decoders == {"observation": "fast"}  # type: ignore[attr-defined]
    assert len(searches) == 2 and fastpath._LAYOUTS_SEEN[key] == layout


def test_payload_rows_evenly_spaced_or_not_are_the_same_bytes() -> None:
    from service.mcapio.gather import rows_at

    raw = np.arange(400, dtype=np.int64).astype(np.uint8)
    for starts in ([3, 40, 77, 114], [3, 40, 90, 114], [5], [0, 12, 24]):
        idx = np.asarray(starts, dtype=np.int64)
        got = np.array(rows_at(raw, idx, 12))
        assert np.array_equal(got, np.stack([raw[s : s + 12] for s in starts]))


def test_a_layout_is_read_in_runs_of_adjacent_values_of_one_type() -> None:
    from service.mcapio.fastpath import _runs

    layout = ((4, "<f8", 8), (12, "<f8", 8), (20, "<f4", 4), (24, "<f4", 4), (40, "<f8", 8))
    assert _runs(layout) == ((0, 2, 4, "<f8", 8), (2, 2, 20, "<f4", 4), (4, 1, 40, "<f8", 8))
    # proto2's unpacked repeated doubles: a tag byte before each value, one strided run.
    tagged = ((1, "<f8", 8), (10, "<f8", 8), (19, "<f8", 8), (30, "<f8", 8))
    assert _runs(tagged) == ((0, 3, 1, "<f8", 9), (3, 1, 30, "<f8", 8))


def test_values_with_a_tag_before_each_are_read_exactly() -> None:
    from service.mcapio.fastpath import fixed_layout

    rng = np.random.default_rng(4)
    truth = rng.normal(size=(50, 5))
    truth[3, 2] = np.nan
    # Each message: a 3-byte lead, then (tag byte, float64) per value, as proto2 writes them.
    raw = np.zeros((50, 3 + 9 * 5), dtype=np.uint8)
    raw[:, :3] = (7, 1, 2)
    for k in range(5):
        raw[:, 3 + 9 * k] = 0x09
        raw[:, 4 + 9 * k : 12 + 9 * k] = truth[:, k : k + 1].astype("<f8").view(np.uint8)

    def row(payload: bytes) -> list[float]:
        return [float(np.frombuffer(payload[4 + 9 * k : 12 + 9 * k], "<f8")[0]) for k in range(5)]

    values = fixed_layout(raw, row)
    assert values is not None
    assert np.array_equal(values, truth, equal_nan=True)
    # A view of a wider matrix (not contiguous) reads the same.
    wide = np.zeros((50, raw.shape[1] + 5), dtype=np.uint8)
    wide[:, : raw.shape[1]] = raw
    got = fixed_layout(wide[:, : raw.shape[1]], row)
    assert got is not None and np.array_equal(got, truth, equal_nan=True)


def test_record_heads_evenly_spaced_or_not_are_the_file_bytes() -> None:
    import struct

    from service.mcapio.indexed import _heads

    buf = bytearray(2000)
    offsets = [7, 261, 515, 769]  # a steady stream
    for k, off in enumerate([*offsets, 1200]):
        struct.pack_into("<BQH", buf, off, 5, 22 + k, 3 + k)
    data = bytes(buf)
    raw = np.frombuffer(data, dtype=np.uint8)
    for starts in (offsets, [*offsets, 1200], [1200], []):
        op, length, channel = _heads(data, raw, np.asarray(starts, dtype=np.int64))
        want = [struct.unpack_from("<BQH", data, s) for s in starts]
        assert op.tolist() == [w[0] for w in want]
        assert length.tolist() == [w[1] for w in want] and length.dtype == np.int64
        assert channel.tolist() == [w[2] for w in want]


def test_a_message_index_that_lies_sends_the_chunk_to_the_record_scan(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An entry pointing one byte off: the checks catch it, and the chunk is read record by
    record, so the arrays are those of the honest file."""
    import struct

    from tests import hostile

    rng = np.random.default_rng(8)
    honest = tmp_path / "honest.mcap"
    with open(honest, "wb") as f:
        write_episode(f, actions=rng.normal(size=(300, 7)), observations=rng.normal(size=(300, 14)))
    data = honest.read_bytes()
    index = next(i for i, (op, _, _) in enumerate(hostile.records(data)) if op == 0x07)
    body = bytearray(hostile.body_of(data, index))
    (offset,) = struct.unpack_from("<Q", body, 6 + 16 * 10 + 8)  # the 11th entry's offset
    struct.pack_into("<Q", body, 6 + 16 * 10 + 8, offset + 1)
    lying = tmp_path / "lying.mcap"
    lying.write_bytes(hostile.replace_record(data, index, 0x07, bytes(body)))
    from service.mcapio.reader import ReadSession

    scanned: list[int] = []
    scan = ReadSession.records

    def counted(session: ReadSession, data: bytes) -> None:
        scanned.append(1)
        scan(session, data)

    monkeypatch.setattr(ReadSession, "records", counted)
    want = decode_episode(honest, DEFAULT, LIMITS)
    assert scanned == []  # the honest index is used
    _same(decode_episode(lying, DEFAULT, LIMITS), want)
    assert scanned  # the lying one is not

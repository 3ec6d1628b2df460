"""The upload check's walk over a chunk's Message records (service/mcapio/verify.py): where
the records repeat a pattern, runs of them are compared at once; the walk must stop exactly
where stepping over them one by one stops, and a file must get the same answer either way."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.mcapio import verify
from service.mcapio.format import FormatError

KNOWN = {1, 2, 3}


def message(channel: int, payload: int, t: int = 0) -> bytes:
    body = struct.pack("<HIQQ", channel, t, t, t) + bytes([t % 251]) * payload
    return struct.pack("<BQ", 0x05, len(body)) + body


def run_of(pattern: list[tuple[int, int]], repeats: int) -> list[bytes]:
    return [message(ch, size, t) for t in range(repeats) for ch, size in pattern]


def stream() -> verify.RecordStream:
    refs = verify.References(1 << 20)
    refs.channels.update(KNOWN)
    return verify.RecordStream(refs, "chunk at offset 0")


def one_by_one(data: bytes) -> int:
    """Where stepping over whole Message records one at a time stops."""
    return stream()._step(memoryview(data), 0, len(data), len(data))


def outcome(data: bytes, piece: int) -> str:
    s = stream()
    try:
        for i in range(0, len(data), piece):
            s.feed(data[i : i + piece])
        s.finish()
    except FormatError as exc:
        return str(exc)
    return "ok"


def _opcode(r: bytes) -> bytes:
    return b"\x42" + r[1:]


def _longer(r: bytes) -> bytes:
    return r[:1] + struct.pack("<Q", struct.unpack_from("<Q", r, 1)[0] + 1) + r[9:]


def _shorter(r: bytes) -> bytes:
    return r[:1] + struct.pack("<Q", struct.unpack_from("<Q", r, 1)[0] - 1) + r[9:]


def _unknown_channel(r: bytes) -> bytes:
    return r[:9] + struct.pack("<H", 9) + r[11:]


def _other_channel(r: bytes) -> bytes:  # still a known one: the pattern changes, nothing is wrong
    return r[:9] + struct.pack("<H", 3) + r[11:]


def _payload_byte(r: bytes) -> bytes:  # only a CRC sees this
    return r[:-1] + bytes([r[-1] ^ 0xFF])


def _head_too_short(r: bytes) -> bytes:
    return struct.pack("<BQ", 0x05, 5) + bytes(5)


MUTATIONS = [
    _opcode,
    _longer,
    _shorter,
    _unknown_channel,
    _other_channel,
    _payload_byte,
    _head_too_short,
]


@settings(max_examples=300, deadline=None)
@given(
    pattern=st.lists(
        st.tuples(st.sampled_from(sorted(KNOWN)), st.integers(0, 60)), min_size=1, max_size=9
    ),
    repeats=st.integers(1, 80),
    where=st.floats(0, 1),
    change=st.sampled_from([None, *MUTATIONS]),
    cut=st.integers(0, 40),
    piece=st.sampled_from([1 << 20, 4096, 1000, 97]),
)
def test_the_walk_stops_where_stepping_one_by_one_stops(
    pattern: list[tuple[int, int]],
    repeats: int,
    where: float,
    change: object,
    cut: int,
    piece: int,
) -> None:
    recs = run_of(pattern, repeats)
    k = min(int(where * len(recs)), len(recs) - 1)
    if change is not None:
        recs[k] = change(recs[k])  # type: ignore[operator]
    data = b"".join(recs)
    if cut:
        data = data[:-cut]  # the chunk ends inside a record
    assert stream()._whole_messages(memoryview(data), 0, len(data)) == one_by_one(data)
    # Fed in pieces, the answer is the one of a walk that never compares runs at once.
    expected = outcome_without_runs(data, piece)
    assert outcome(data, piece) == expected


def outcome_without_runs(data: bytes, piece: int) -> str:
    real = verify._leap
    verify._leap = lambda view, pos, end, seen: pos
    try:
        return outcome(data, piece)
    finally:
        verify._leap = real


@pytest.mark.parametrize("change", MUTATIONS, ids=lambda f: f.__name__.strip("_"))
def test_a_wrong_record_deep_in_a_steady_run_is_where_the_walk_stops(change: object) -> None:
    # Two channels at one rate, interleaved, as a recorder writes them; the wrong record is far
    # past the records stepped over one by one, inside a run compared at once.
    recs = run_of([(1, 56), (2, 112)], 400)
    recs[613] = change(recs[613])  # type: ignore[operator]
    data = b"".join(recs)
    stop = stream()._whole_messages(memoryview(data), 0, len(data))
    assert stop == one_by_one(data)
    start = sum(map(len, recs[:613]))
    if change in (_other_channel, _payload_byte):
        assert stop == len(data)
    elif change in (_longer, _shorter):  # the records after it are read out of step
        assert stop > start
    else:
        assert stop == start


def test_messages_of_varying_sizes_are_stepped_over_one_by_one() -> None:
    recs = [message(1 + t % 2, (t * 7919) % 97, t) for t in range(3000)]
    data = b"".join(recs)
    assert stream()._whole_messages(memoryview(data), 0, len(data)) == len(data)
    recs[2500] = _unknown_channel(recs[2500])
    assert outcome(b"".join(recs), 1 << 20) == (
        "chunk at offset 0: a Message names Channel 9, which no earlier record defines"
    )

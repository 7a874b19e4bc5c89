"""The open sensor packet: COBS, CRC-32C, encode/decode, damage handling, the documented example."""

from __future__ import annotations

import re

import numpy as np
import pytest
from _paths import ROOT
from hypothesis import example, given, settings
from hypothesis import strategies as st

from axisbridge.errors import AxisBridgeError, SensorPacketError
from axisbridge.model.presets import SENSORED_BONES
from axisbridge.protocols.cobs import cobs_decode, cobs_encode, max_encoded_size
from axisbridge.protocols.crc import crc8, crc32c, crc32c_bytewise
from axisbridge.protocols.sensor_packet import (
    HEADER,
    MAX_FRAME_BYTES,
    MAX_RECORDS,
    MODULE_SEGMENTS,
    PacketDecoder,
    SensorCrcError,
    SensorFramingError,
    SensorPacket,
    SensorRecord,
    decode_datagram,
    decode_datagram_packets,
    decode_frame,
    decode_payload,
    encode_packet,
    encode_payload,
    sequence_delta,
)

DOC = ROOT / "docs" / "sensor-protocol.md"


def f32(values: list[float]) -> np.ndarray:
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def make_packet(seq: int, n: int = 17, mag: bool = True, quat: bool = True, seed: int = 0) -> SensorPacket:
    """A packet whose values are float32-exact, so a round trip compares equal."""
    rng = np.random.default_rng(seed + seq)
    ids = list(MODULE_SEGMENTS)[:n]
    recs = [
        SensorRecord(
            m,
            f32(rng.normal(0, 1, 3)),
            f32(rng.normal(0, 3, 3)),
            f32(rng.normal(0, 40, 3)) if mag else None,
            f32(rng.normal(0, 1, 4)) if quat else None,
        )
        for m in ids
    ]
    return SensorPacket(1, 3, seq, 1_000_000 + seq * 8333, recs)


# -- CRC and COBS ------------------------------------------------------------


def test_crc_check_values() -> None:
    assert crc32c(b"123456789") == 0xE3069283
    assert crc32c_bytewise(b"123456789") == 0xE3069283
    assert crc8(b"123456789") == 0xF4  # CRC-8/SMBUS check value
    assert crc32c(b"") == 0


@settings(deadline=None)
@given(st.binary(max_size=2100), st.integers(0, 2100))
def test_crc32c_slicing_matches_bytewise_and_continues(data: bytes, cut: int) -> None:
    assert crc32c(data) == crc32c_bytewise(data)
    cut = min(cut, len(data))
    assert crc32c(data[cut:], crc32c(data[:cut])) == crc32c(data)


def test_cobs_known_vectors() -> None:
    # vectors from the COBS paper / Wikipedia
    assert cobs_encode(b"") == b"\x01"
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x00\x00") == b"\x01\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"
    run = bytes(range(1, 255))  # 254 non-zero bytes
    assert cobs_encode(run)[:1] == b"\xff"
    assert cobs_decode(b"\xff" + run) == run  # without the optional trailing 0x01
    assert cobs_decode(b"\xff" + run + b"\x01") == run
    # a zero right after a full 254-byte block: the 0xFF block carries no implied zero, the next code does
    assert cobs_encode(run + b"\x00\x07") == b"\xff" + run + b"\x01\x02\x07"
    assert cobs_decode(b"\xff" + run + b"\x01\x02\x07") == run + b"\x00\x07"


@given(st.binary(max_size=2000))
@example(bytes(range(1, 255)) + b"\x00")
@example(bytes(range(1, 255)) + b"\x00\x07")
@example(bytes(range(1, 255)) * 2)
def test_cobs_round_trip(data: bytes) -> None:
    enc = cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= max_encoded_size(len(data))
    assert cobs_decode(enc) == data


def test_cobs_decode_errors_carry_offsets() -> None:
    with pytest.raises(SensorPacketError) as err:
        cobs_decode(b"\x05\x11\x22", offset=100)
    assert err.value.offset == 100
    with pytest.raises(SensorPacketError) as err:
        cobs_decode(b"\x02\x11\x00\x22", offset=10)
    assert err.value.offset == 12


# -- round trips ----------------------------------------------------------


def test_module_segments_cover_the_sensored_bones() -> None:
    assert sorted(MODULE_SEGMENTS.values()) == sorted(SENSORED_BONES)
    # SPEC section 7's node ids, written out (the simulator shares the table, so no round trip would see a swap);
    # the shoulders' 0x5B and 0x7E are ours (docs/sensor-protocol.md)
    assert MODULE_SEGMENTS == {
        0x01: "Hips",
        0x02: "RightUpLeg",
        0x03: "RightLeg",
        0x04: "RightFoot",
        0x24: "LeftUpLeg",
        0x25: "LeftLeg",
        0x26: "LeftFoot",
        0x48: "Spine3",
        0x5A: "Head",
        0x5B: "RightShoulder",
        0x5C: "RightArm",
        0x5D: "RightForeArm",
        0x5E: "RightHand",
        0x7E: "LeftShoulder",
        0x7F: "LeftArm",
        0x80: "LeftForeArm",
        0x81: "LeftHand",
    }


def test_a_packet_of_the_most_records_round_trips() -> None:
    records = [SensorRecord(m, f32([0.0, 1.0, 0.0]), f32([0.1, 0.2, 0.3])) for m in range(MAX_RECORDS)]
    full = SensorPacket(1, 3, 7, 123, records)
    assert decode_frame(encode_packet(full)[1:-1]) == full
    with pytest.raises(SensorPacketError, match="records"):
        encode_packet(SensorPacket(1, 3, 8, 123, [*records, SensorRecord(200, f32([0, 1, 0]), f32([0, 0, 0]))]))


@pytest.mark.parametrize("mag,quat", [(False, False), (True, False), (False, True), (True, True)])
def test_round_trip_each_layout(mag: bool, quat: bool) -> None:
    p = make_packet(7, mag=mag, quat=quat)
    wire = encode_packet(p)
    assert wire[0] == 0 and wire[-1] == 0 and 0 not in wire[1:-1]
    q = decode_datagram(wire)
    assert q == p
    assert q.records[0].segment == "Hips"
    assert q.records[0].accel.dtype == np.float64 and q.records[0].accel.shape == (3,)
    assert (q.records[0].mag is None) == (not mag) and (q.records[0].quat is None) == (not quat)


def test_mixed_layouts_and_empty_packet() -> None:
    p = make_packet(1)
    for k, r in enumerate(p.records):
        if k % 3 == 0:
            r.mag = None
        if k % 2 == 0:
            r.quat = None
    assert decode_datagram(encode_packet(p)) == p
    empty = SensorPacket(1, 0, 0, 0, [])
    assert decode_datagram(encode_packet(empty)) == empty


finite32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)
vec3 = st.lists(finite32, min_size=3, max_size=3)
vec4 = st.lists(finite32, min_size=4, max_size=4)


@st.composite
def packets(draw: st.DrawFn) -> SensorPacket:
    ids = draw(st.lists(st.integers(0, 255), unique=True, max_size=MAX_RECORDS))
    recs = [
        SensorRecord(m, f32(draw(vec3)), f32(draw(vec3)), draw(st.none() | vec3.map(f32)), draw(st.none() | vec4.map(f32))) for m in ids
    ]
    return SensorPacket(
        1, draw(st.integers(0, 0xFFFF)), draw(st.integers(0, 0xFFFFFFFF)), draw(st.integers(0, 2**64 - 1)), recs, draw(st.integers(0, 255))
    )


@settings(max_examples=50, deadline=None)
@given(packets())
def test_random_packets_survive_encode_decode(p: SensorPacket) -> None:
    wire = encode_packet(p)
    assert len(wire) - 2 <= MAX_FRAME_BYTES
    assert decode_datagram(wire) == p
    dec = PacketDecoder()
    # split the stream at an arbitrary point: reassembly must not care
    cut = len(wire) // 3
    got = dec.feed(wire[:cut]) + dec.feed(wire[cut:])
    assert got == [p] and dec.packets == 1


def test_stream_byte_by_byte_and_in_one_chunk() -> None:
    pkts = [make_packet(i, n=5) for i in range(6)]
    stream = b"".join(encode_packet(p) for p in pkts)
    dec = PacketDecoder()
    got: list[SensorPacket] = []
    for i in range(len(stream)):
        got += dec.feed(stream[i : i + 1])
    assert got == pkts
    assert PacketDecoder().feed(stream) == pkts


def test_sequence_delta_wraps() -> None:
    assert sequence_delta(5, 6) == 0
    assert sequence_delta(5, 8) == 2
    assert sequence_delta(0xFFFFFFFF, 0) == 0
    assert sequence_delta(0xFFFFFFFE, 1) == 2


# -- damage: each loses only the packet it hits ------------------------------


def _stream(n: int = 10) -> tuple[list[SensorPacket], list[bytes]]:
    pkts = [make_packet(i, n=4) for i in range(n)]
    return pkts, [encode_packet(p) for p in pkts]


def _run(stream: bytes, chunk: int = 37) -> tuple[list[SensorPacket], PacketDecoder]:
    dec = PacketDecoder()
    got: list[SensorPacket] = []
    for i in range(0, len(stream), chunk):
        got += dec.feed(stream[i : i + chunk])
    return got, dec


def _errors(dec: PacketDecoder) -> int:
    return dec.framing_errors + dec.crc_errors + dec.bad_packets


@pytest.mark.parametrize("where", [1, 5, 30, -3, -2])
def test_dropped_byte_loses_only_that_packet(where: int) -> None:
    pkts, frames = _stream()
    f = frames[4]
    i = where % len(f)
    frames[4] = f[:i] + f[i + 1 :]
    got, dec = _run(b"".join(frames))
    assert got == pkts[:4] + pkts[5:]
    assert _errors(dec) >= 1 and dec.skipped_bytes > 0
    assert dec.packets == 9


def test_dropped_delimiter_loses_nothing() -> None:
    pkts, frames = _stream()
    frames[4] = frames[4][:-1]  # the trailing 0x00 of packet 4 is lost
    got, dec = _run(b"".join(frames))
    assert got == pkts  # the next packet's leading 0x00 still delimits
    assert _errors(dec) == 0
    frames[5] = frames[5][1:]  # and the leading one of packet 5: 4 and 5 merge
    got, dec = _run(b"".join(frames))
    assert got == pkts[:4] + pkts[6:]
    assert _errors(dec) == 1


@pytest.mark.parametrize("where,mask", [(3, 0x01), (25, 0x80), (60, 0xFF), (-6, 0x10)])
def test_flipped_byte_loses_only_that_packet(where: int, mask: int) -> None:
    pkts, frames = _stream()
    f = bytearray(frames[6])
    i = where % len(f)
    f[i] ^= mask
    frames[6] = bytes(f)
    got, dec = _run(b"".join(frames))
    assert got == pkts[:6] + pkts[7:]
    assert _errors(dec) >= 1
    if f[i] != 0:  # a byte that did not become a delimiter is exactly one CRC or COBS fault
        assert _errors(dec) == 1


def test_flip_caught_by_crc_is_counted_as_crc_error() -> None:
    pkts, frames = _stream(3)
    raw = bytearray(encode_payload(pkts[1]))
    raw[30] ^= 0x04  # a float bit inside a record
    frames[1] = b"\x00" + cobs_encode(bytes(raw)) + b"\x00"
    got, dec = _run(b"".join(frames))
    assert got == [pkts[0], pkts[2]]
    assert dec.crc_errors == 1 and dec.framing_errors == 0 and dec.bad_packets == 0
    assert isinstance(dec.last_error, SensorCrcError)


def test_garbage_between_and_inside_packets() -> None:
    pkts, frames = _stream()
    rng = np.random.default_rng(5)
    garbage = rng.integers(0, 256, 300, dtype=np.uint8).tobytes()
    stream = b"".join(frames[:3]) + garbage + b"".join(frames[3:])
    got, dec = _run(stream)
    assert got == pkts
    assert _errors(dec) >= 1 and dec.skipped_bytes >= 250
    # garbage spliced into the middle of packet 5 loses packet 5 only
    f = frames[5]
    frames[5] = f[:40] + garbage + f[40:]
    got, dec = _run(b"".join(frames))
    assert got == pkts[:5] + pkts[6:]


def test_truncated_packet_loses_only_itself() -> None:
    pkts, frames = _stream()
    frames[2] = frames[2][: len(frames[2]) // 2]  # cut off mid-packet, no trailing delimiter
    got, dec = _run(b"".join(frames))
    assert got == pkts[:2] + pkts[3:]
    assert _errors(dec) == 1


def test_endless_garbage_without_delimiter_is_bounded() -> None:
    pkts, frames = _stream(2)
    junk = bytes([0x55]) * (3 * MAX_FRAME_BYTES)
    got, dec = _run(frames[0] + junk + frames[1], chunk=500)
    assert got == pkts
    assert dec.framing_errors == 1  # one fault for the whole run
    assert dec.skipped_bytes >= len(junk)


def test_bad_contents_with_good_crc_are_bad_packets() -> None:
    def reframe(raw: bytes) -> bytes:
        body = raw[:-4]
        return b"\x00" + cobs_encode(body + crc32c(body).to_bytes(4, "little")) + b"\x00"

    good = encode_payload(make_packet(1, n=3))
    bad_version = bytearray(good)
    bad_version[2] = 9
    bad_flags = bytearray(good)
    bad_flags[HEADER.size + 1] = 0x04
    dup = make_packet(1, n=3)
    dup_raw = bytearray(encode_payload(dup))
    dup_raw[HEADER.size + 54] = dup_raw[HEADER.size]  # second record gets the first record's id
    nan_raw = bytearray(good)
    nan_raw[HEADER.size + 2 : HEADER.size + 6] = np.float32(np.nan).tobytes()
    too_many = bytearray(good)
    too_many[6] = MAX_RECORDS + 1
    bad_magic = bytearray(good)
    bad_magic[0:2] = b"XY"
    trailing = bytearray(good[:-4] + b"\x07" + good[-4:])  # one byte after the last record
    mixed = make_packet(1, n=3)
    mixed.records[1] = SensorRecord(mixed.records[1].module_id, mixed.records[1].accel, mixed.records[1].gyro)
    mixed_raw = encode_payload(mixed)
    trailing_mixed = bytearray(mixed_raw[:-4] + b"\x07" + mixed_raw[-4:])
    cases = {
        "unsupported packet version 9": bad_version,
        "flags 0x04 set bits unknown": bad_flags,
        "appears twice": dup_raw,
        "non-finite": nan_raw,
        "record count 33 exceeds": too_many,
        "needs 54 bytes, 10 left": bytearray(good[:-4][:30] + good[-4:]),
        "bad magic": bad_magic,
        "1 bytes follow the last of 3 records": trailing,
        "1 bytes follow the last of 3 records ": trailing_mixed,
    }
    dec = PacketDecoder()
    frames = [reframe(bytes(c)) for c in cases.values()]
    stream = b"".join(frames) + encode_packet(make_packet(2, n=3))
    got = dec.feed(stream)
    assert [p.sequence for p in got] == [2]
    assert dec.bad_packets == len(cases) and dec.crc_errors == 0 and dec.framing_errors == 0
    assert dec.skipped_bytes == sum(len(f) - 2 for f in frames)  # each discarded frame's bytes, delimiters apart
    for words, c in cases.items():
        with pytest.raises(SensorPacketError, match=words.strip()):
            decode_payload(bytes(c[:-4]) + crc32c(bytes(c[:-4])).to_bytes(4, "little"))


def test_strict_datagram_errors_say_where() -> None:
    a, b = encode_packet(make_packet(1, n=2)), encode_packet(make_packet(2, n=2))
    assert [p.sequence for p in decode_datagram_packets(a + b)] == [1, 2]
    assert decode_datagram(a[1:-1]).sequence == 1  # delimiters are optional at datagram edges
    with pytest.raises(SensorPacketError, match="holds 2 packets"):
        decode_datagram(a + b)
    raw = bytearray(encode_payload(make_packet(2, n=2)))
    raw[40] ^= 0x80
    damaged = a + b"\x00" + cobs_encode(bytes(raw)) + b"\x00"
    with pytest.raises(SensorCrcError) as err:
        decode_datagram_packets(damaged)
    assert err.value.offset == len(a) + 1  # the second frame starts after its leading 0x00
    assert f"at byte {len(a) + 1}" in str(err.value)
    with pytest.raises(SensorFramingError) as ferr:
        decode_frame(b"\x09\x01\x02", offset=77)
    assert ferr.value.offset == 77
    assert isinstance(ferr.value, AxisBridgeError) and isinstance(ferr.value, ValueError)


def test_hub_id_is_the_former_name_of_suit_id() -> None:
    p = SensorPacket(1, 7, 0, 0, [])
    assert p.hub_id == p.suit_id == 7
    p.hub_id = 9
    assert p.suit_id == 9 and decode_payload(encode_payload(p)).suit_id == 9


def test_encoder_refuses_bad_packets_with_reasons() -> None:
    p = make_packet(1, n=2)
    with pytest.raises(SensorPacketError, match="sequence"):
        encode_packet(SensorPacket(1, 0, 2**32, 0, []))
    with pytest.raises(SensorPacketError, match="suit_id"):
        encode_packet(SensorPacket(1, -1, 0, 0, []))
    with pytest.raises(SensorPacketError, match="version"):
        encode_packet(SensorPacket(2, 0, 0, 0, []))
    with pytest.raises(SensorPacketError, match="appears twice"):
        encode_packet(SensorPacket(1, 0, 0, 0, [p.records[0], p.records[0]]))
    with pytest.raises(SensorPacketError, match=r"record 1 .*gyro must have shape \(3,\)"):
        encode_packet(SensorPacket(1, 0, 0, 0, [p.records[0], SensorRecord(9, [0, 0, 1], [0, 0])]))
    with pytest.raises(SensorPacketError, match="non-finite"):
        encode_packet(SensorPacket(1, 0, 0, 0, [SensorRecord(9, [0, np.inf, 1], [0, 0, 0])]))
    with pytest.raises(SensorPacketError, match="at most"):
        encode_packet(SensorPacket(1, 0, 0, 0, [SensorRecord(i, [0, 0, 1], [0, 0, 0]) for i in range(MAX_RECORDS + 1)]))


# -- the documented example ---------------------------------------------------


def _doc_hex(marker: str) -> bytes:
    text = DOC.read_text(encoding="utf-8")
    m = re.search(rf"<!-- {marker} -->\s*```hex\n(.*?)```", text, re.S)
    assert m, f"no ```hex block after <!-- {marker} --> in {DOC}"
    return bytes.fromhex(m.group(1))


def test_doc_example_hex_equals_encoder_output() -> None:
    p = SensorPacket(
        1,
        1,
        42,
        1_000_000,
        [
            SensorRecord(
                0x01,
                np.array([0.0, 1.0, 0.0]),
                np.array([0.5, -0.25, 0.125]),
                np.array([20.5, -3.25, 42.0]),
                np.array([1.0, 0.0, 0.0, 0.0]),
            ),
            SensorRecord(0x5A, np.array([0.0625, 0.96875, -0.125]), np.array([0.0, 0.0, 1.5])),
        ],
    )
    payload, wire = _doc_hex("example-payload"), _doc_hex("example-wire")
    assert encode_payload(p) == payload
    assert encode_packet(p) == wire
    assert decode_datagram(wire) == p
    assert f"0x{crc32c(payload[:-4]):08X}" in DOC.read_text(encoding="utf-8")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=60), min_size=1, max_size=8), st.integers(1, 200))
def test_garbage_between_packets_never_costs_a_packet(garbage: list[bytes], chunk: int) -> None:
    pkts = [make_packet(i, n=3) for i in range(len(garbage) + 1)]
    stream = encode_packet(pkts[0]) + b"".join(g + encode_packet(p) for g, p in zip(garbage, pkts[1:]))
    got, dec = _run(stream, chunk)
    assert got == pkts
    assert dec.packets == len(pkts)

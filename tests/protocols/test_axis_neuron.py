"""The Axis Neuron wire format (SPEC section 6): encoders, decoders, stream reassembly, resync."""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from axisbridge.errors import AxisBridgeError, ProtocolError
from axisbridge.model.calc import CalcData
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59
from axisbridge.protocols import axis_neuron as an


def _values(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-180, 180, n).astype(np.float32)


def _calc(n_bones: int, seed: int = 0) -> CalcData:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(3, n_bones, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    bones = CALC_BONES_21 if n_bones == 21 else CALC_BONES_59
    return CalcData(
        bones,
        rng.normal(size=(3, n_bones, 3)),
        rng.normal(size=(3, n_bones, 3)),
        q,
        rng.normal(size=(3, n_bones, 3)),
        rng.normal(size=(3, n_bones, 3)),
        rng.uniform(0, 1, (3, 2)),
    )


def _stream(n: int = 6, with_calc: bool = True) -> tuple[bytes, list[tuple[str, int, int]]]:
    """A byte stream of BVH (and calc) packets and the (kind, avatar, frame) it holds."""
    chunks, want = [], []
    for i in range(n):
        chunks.append(an.encode_bvh_binary(_values(180, i), i % 2, f"A{i % 2}", i))
        want.append(("bvh", i % 2, i))
        if with_calc:
            chunks.append(an.encode_calc_binary(_values(946, 100 + i), 0, "A0", i))
            want.append(("calc", 0, i))
    return b"".join(chunks), want


def _ids(packets: list[an.AxisPacket]) -> list[tuple[str, int, int | None]]:
    return [(p.kind, p.avatar_index, p.frame_index) for p in packets]


# ----------------------------------------------------------------- layout
def test_header_structs_are_64_bytes_and_tokens_sit_at_both_ends() -> None:
    assert an.BVH_HEADER.size == an.CALC_HEADER.size == an.HEADER_SIZE == 64
    pkt = an.encode_bvh_binary(_values(180), 3, "Avatar00", 77)
    assert pkt[:2] == b"\xff\xdd" and pkt[62:64] == b"\xff\xee" and len(pkt) == 64 + 180 * 4
    t1, _ver, count, disp, ref, idx, name, frame, *_res, t2 = struct.unpack_from("<HIHBBI32sIIIIH", pkt)
    assert (t1, count, disp, ref, idx, frame, t2) == (0xDDFF, 180, 0, 0, 3, 77, 0xEEFF)
    assert name == b"Avatar00".ljust(32, b"\0")
    cpk = an.encode_calc_binary(_values(946), 1, "B", 5)
    t1, _ver, count, idx, name, frame, *_res, t2 = struct.unpack_from("<HIII32sIIIIH", cpk)
    assert (t1, count, idx, frame, t2) == (0x88FF, 946, 1, 5, 0x99FF)


def test_value_counts_follow_spec() -> None:
    assert an.bvh_value_count(59, True) == 354
    assert an.bvh_value_count(59, False) == 180
    assert an.bvh_value_count(59, True, True) == 360
    assert an.bvh_value_count(59, False, True) == 186
    assert an.calc_value_count(21) == 338 and an.calc_value_count(59) == 946
    assert an.calc_value_count(21, False) == 336 and an.calc_value_count(59, False) == 944
    assert an.bvh_layout(186) == (False, True)
    assert an.calc_layout(944) == (59, False)
    with pytest.raises(ProtocolError, match="181 values"):
        an.bvh_layout(181)
    with pytest.raises(ProtocolError, match="337 values"):
        an.calc_layout(337)


# ------------------------------------------------------------ round trips
@pytest.mark.parametrize("disp,ref", [(False, False), (True, False), (False, True), (True, True)])
def test_bvh_binary_round_trip(disp: bool, ref: bool) -> None:
    v = _values(an.bvh_value_count(59, disp, ref))
    pkt = an.decode_binary(an.encode_bvh_binary(v, 2, "Avatar02", 123456, disp, ref))
    assert (pkt.kind, pkt.avatar_index, pkt.avatar_name, pkt.frame_index) == ("bvh", 2, "Avatar02", 123456)
    assert (pkt.with_disp, pkt.with_reference) == (disp, ref)
    assert pkt.data_version == an.DEFAULT_DATA_VERSION
    np.testing.assert_array_equal(pkt.values, v)
    np.testing.assert_array_equal(pkt.bvh_values, v[6:] if ref else v)
    assert (pkt.reference is None) == (not ref)


@pytest.mark.parametrize("n_bones,contact", [(21, True), (59, True), (21, False), (59, False)])
def test_calc_binary_round_trip_through_calc_data(n_bones: int, contact: bool) -> None:
    calc = _calc(n_bones)
    values = an.calc_to_values(calc, 1, contact=contact)
    assert values.size == an.calc_value_count(n_bones, contact)
    if contact:  # contact sits right after bone 21
        np.testing.assert_array_equal(values[336:338], calc.contact[1])
    pkt = an.decode_binary(an.encode_calc_binary(values, 0, "Avatar00", 9))
    assert pkt.kind == "calc" and pkt.frame_index == 9
    back = an.values_to_calc(pkt.values)
    assert back.bones == calc.bones
    for key in ("X", "V", "Q", "A", "W"):
        np.testing.assert_allclose(getattr(back, key)[0], getattr(calc, key)[1], atol=1e-6)
    np.testing.assert_allclose(back.contact[0], calc.contact[1] if contact else [0, 0], atol=1e-6)
    np.testing.assert_array_equal(an.calc_to_values(calc)[1], an.calc_to_values(calc, 1))


@pytest.mark.parametrize("disp,ref", [(False, False), (True, True)])
def test_bvh_string_round_trip(disp: bool, ref: bool) -> None:
    v = _values(an.bvh_value_count(59, disp, ref)).astype(np.float64)
    text = an.encode_string(v, 1, "Avatar01")
    assert text.startswith(b"1 Avatar01 ") and text.endswith(b"||")
    dec = an.StringStreamDecoder("bvh")
    (pkt,) = dec.feed(text)
    assert (pkt.avatar_index, pkt.avatar_name, pkt.frame_index) == (1, "Avatar01", None)
    assert (pkt.with_disp, pkt.with_reference) == (disp, ref)
    np.testing.assert_allclose(pkt.values, v, atol=5e-7)


@pytest.mark.parametrize("n_bones", [21, 59])
def test_calc_string_round_trip_prefixed_and_lines(n_bones: int) -> None:
    v = an.calc_to_values(_calc(n_bones), 0)
    (a,) = an.StringStreamDecoder("calc").feed(an.encode_string(v, 0, "Avatar00"))
    assert a.avatar_name == "Avatar00"
    line = an.encode_calc_line(v)
    assert line.endswith(b"\n") and not line.startswith(b"0 Avatar")
    dec = an.StringStreamDecoder("calc")
    b1, b2 = dec.feed(line + line)
    for pkt in (a, b1, b2):
        np.testing.assert_allclose(pkt.values, v, atol=5e-7)
    assert (b1.avatar_index, b1.avatar_name) == (0, "")


def test_string_datagram_needs_no_separator() -> None:
    v = _values(180)
    frame = an.encode_string(v, 0, "x").removesuffix(b"||")
    (pkt,) = an.StringStreamDecoder("bvh").decode_datagram(frame)
    np.testing.assert_allclose(pkt.values, v, atol=5e-5)


def test_encoder_refuses_bad_names() -> None:
    with pytest.raises(ProtocolError, match="32-byte"):
        an.encode_bvh_binary(_values(180), avatar_name="x" * 32)
    with pytest.raises(ProtocolError, match="whitespace"):
        an.encode_string(_values(180), avatar_name="two words")
    assert issubclass(ProtocolError, AxisBridgeError)


def test_decode_binary_reports_where() -> None:
    pkt = an.encode_bvh_binary(_values(180))
    with pytest.raises(ProtocolError, match="at byte 62: .*Token2"):
        an.decode_binary(pkt[:62] + b"\0\0" + pkt[64:])
    with pytest.raises(ProtocolError, match="784 bytes.*780 bytes"):
        an.decode_binary(pkt[:-4])
    with pytest.raises(ProtocolError, match="at byte 0"):
        an.decode_binary(b"\0" * 64)


# --------------------------------------------------------- stream decoding
def test_stream_fed_one_byte_at_a_time_equals_whole() -> None:
    data, want = _stream()
    whole = an.StreamDecoder().feed(data)
    assert _ids(whole) == want
    dec = an.StreamDecoder()
    got: list[an.AxisPacket] = []
    for i in range(len(data)):
        got += dec.feed(data[i : i + 1])
    assert _ids(got) == want
    for a, b in zip(got, whole):
        np.testing.assert_array_equal(a.values, b.values)
    assert dec.counters() == {"packets": len(want), "bad_packets": 0, "skipped_bytes": 0}


@settings(max_examples=60, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=10_000), max_size=40))
def test_stream_in_random_chunks_equals_whole(cuts: list[int]) -> None:
    data, want = _stream(4)
    bounds = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    dec = an.StreamDecoder()
    got: list[an.AxisPacket] = []
    for a, b in zip(bounds, bounds[1:]):
        got += dec.feed(data[a:b])
    assert _ids(got) == want
    assert dec.skipped_bytes == 0 and dec.bad_packets == 0 and dec.buffered == 0


@settings(max_examples=40, deadline=None)
@given(cuts=st.lists(st.integers(min_value=0, max_value=100_000), max_size=30))
def test_string_stream_in_random_chunks_equals_whole(cuts: list[int]) -> None:
    frames = [an.encode_string(_values(354, i), i % 3, f"Av{i % 3}") for i in range(5)]
    data = b"".join(frames)
    bounds = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    dec = an.StringStreamDecoder("bvh")
    got: list[an.AxisPacket] = []
    for a, b in zip(bounds, bounds[1:]):
        got += dec.feed(data[a:b])
    assert [(p.avatar_index, p.avatar_name, p.with_disp) for p in got] == [(i % 3, f"Av{i % 3}", True) for i in range(5)]
    for i, p in enumerate(got):
        np.testing.assert_allclose(p.values, _values(354, i), atol=5e-5)


def test_garbage_between_packets_is_skipped_and_counted() -> None:
    rng = np.random.default_rng(1)
    garbage = [bytes(rng.integers(0, 0xFF, size=n, dtype=np.uint8)) for n in (5, 100, 1, 333)]  # no 0xFF byte
    pk = [an.encode_bvh_binary(_values(180, i), 0, "A", i) for i in range(4)]
    data = garbage[0] + pk[0] + garbage[1] + pk[1] + pk[2] + garbage[2] + pk[3] + garbage[3]
    dec = an.StreamDecoder()
    got = dec.feed(data)
    assert [p.frame_index for p in got] == [0, 1, 2, 3]
    assert dec.skipped_bytes == sum(map(len, garbage)) and dec.bad_packets == 0


def test_false_start_tokens_are_skipped() -> None:
    pk = an.encode_bvh_binary(_values(180), 0, "A", 1)
    noise = b"\xff\xdd" + b"\x00" * 70 + b"\xff\x88\xff"  # start tokens without a valid Token2
    dec = an.StreamDecoder()
    assert [p.frame_index for p in dec.feed(noise + pk)] == [1]
    assert dec.skipped_bytes == len(noise)


def test_packet_cut_short_by_the_next_header_is_bad_and_the_next_decodes() -> None:
    pk = [an.encode_bvh_binary(_values(180, i), 0, "A", i) for i in range(3)]
    dec = an.StreamDecoder()
    got = dec.feed(pk[0] + pk[1][:300] + pk[2])  # packet 1 lost its tail
    assert [p.frame_index for p in got] == [0, 2]
    assert dec.bad_packets == 1 and dec.skipped_bytes == 0
    np.testing.assert_array_equal(got[1].values, _values(180, 2))


def test_header_damaged_inside_is_resynchronised() -> None:
    pk = [an.encode_calc_binary(_values(338, i), 0, "A", i) for i in range(3)]
    broken = pk[1][:20] + b"GARBAGE" + pk[1][20:]  # Token2 no longer at byte 62
    dec = an.StreamDecoder()
    got = dec.feed(pk[0] + broken + pk[2])
    assert [p.frame_index for p in got] == [0, 2]
    assert dec.skipped_bytes == len(broken)


def test_garbage_inside_values_resyncs_on_the_next_header() -> None:
    # no checksum on the wire: the damaged packet is read with shifted values, its
    # displaced tail is skipped, and every later packet decodes intact
    pk = [an.encode_bvh_binary(_values(180, i), 0, "A", i) for i in range(3)]
    broken = pk[1][:400] + b"\x01\x02\x03\x04\x05" + pk[1][400:]
    dec = an.StreamDecoder()
    got = dec.feed(pk[0] + broken + pk[2])
    assert [p.frame_index for p in got] == [0, 1, 2]
    assert dec.skipped_bytes == 5
    np.testing.assert_array_equal(got[2].values, _values(180, 2))


def test_wrong_data_count_is_a_counted_bad_packet(caplog: pytest.LogCaptureFixture) -> None:
    good = an.encode_bvh_binary(_values(180), 0, "A", 1)
    wrong = an.encode_bvh_binary(_values(200), 0, "A", 2)
    lying = an.encode_bvh_binary(_values(180), 0, "A", 3, with_disp=True)  # flag says 354
    calc_wrong = an.encode_calc_binary(_values(500), 0, "A", 4)
    dec = an.StreamDecoder(label="test-stream")
    with caplog.at_level(logging.WARNING, logger="axisbridge.protocols.axis_neuron"):
        got = dec.feed(wrong + lying + calc_wrong + good)
    assert [p.frame_index for p in got] == [1]
    assert dec.bad_packets == 3 and dec.skipped_bytes == 0
    assert "test-stream" in caplog.text and "200 values" in caplog.text
    assert "354" in dec.last_error or "500" in dec.last_error


def test_implausible_headers_are_skipped_not_taken_for_packets() -> None:
    # a header announcing more values than any skeleton has, or a WithDisp / WithReference byte other than 0 or 1,
    # is no header: its bytes are skipped and the packet after it decodes
    good = an.encode_bvh_binary(_values(180), 0, "A", 7)
    huge = bytearray(good[:64])
    huge[6:8] = (0xFFFF).to_bytes(2, "little")
    disp2 = bytearray(good[:64])
    disp2[8] = 2
    for fake in (huge, disp2):
        dec = an.StreamDecoder()
        got = dec.feed(bytes(fake) + good)
        assert [p.frame_index for p in got] == [7], fake[:10]
        assert dec.bad_packets == 0 and dec.skipped_bytes == 64


def test_binary_header_carries_the_data_version_of_spec() -> None:
    pkt = an.encode_bvh_binary(_values(180), 0, "A", 1)
    assert pkt[2:6] == bytes([0, 0, 1, 1])  # SPEC section 6: DataVersion 1.1.0.0, little-endian u32
    assert an.decode_binary(pkt).data_version == 0x01010000


def test_an_unprefixed_calc_line_of_zeros_is_not_read_as_a_prefix() -> None:
    # "0 0 ..." could be "<avatar index> <avatar name>" but a number is no avatar name: all 338 values are data
    got = an.StringStreamDecoder("calc").feed(b" ".join([b"0"] * 338) + b"\n")
    assert len(got) == 1 and got[0].values.size == 338


def test_count_checked_against_the_skeleton_size() -> None:
    pkt = an.encode_bvh_binary(_values(an.bvh_value_count(20)), 0, "A", 1)
    assert an.StreamDecoder(n_joints=59).feed(pkt) == []
    assert len(an.StreamDecoder(n_joints=20).feed(pkt)) == 1


def test_datagram_with_truncated_packet_is_bad() -> None:
    pk = an.encode_bvh_binary(_values(180), 0, "A", 1)
    dec = an.StreamDecoder()
    assert len(dec.decode_datagram(pk + pk)) == 2
    assert dec.decode_datagram(pk[:-8]) == []
    assert dec.bad_packets == 1 and dec.buffered == 0
    assert len(dec.decode_datagram(pk)) == 1


def test_string_garbage_and_bad_counts_are_counted() -> None:
    good = an.encode_string(_values(180), 0, "A")
    dec = an.StringStreamDecoder("bvh")
    got = dec.feed(b"junk text||" + good + b"0 A 1.0 2.0 3.0||" + b"0 A 1.0 x 3.0||" + good + b"\n")
    assert len(got) == 2
    assert dec.bad_packets == 3
    assert len(dec.feed(b"\x00\xff" * 40_000)) == 0  # no separator: dropped once it is too long
    assert dec.buffered == 0 and dec.skipped_bytes >= 80_000
    assert len(dec.feed(b"||" + good)) == 1


def test_reset_drops_the_partial_packet() -> None:
    pk = an.encode_bvh_binary(_values(180), 0, "A", 1)
    dec = an.StreamDecoder()
    assert dec.feed(pk[:100]) == []
    dec.reset()
    assert dec.skipped_bytes == 100
    assert len(dec.feed(pk)) == 1


def test_a_packet_whose_tail_may_hold_a_header_waits_for_its_bytes() -> None:
    # the last value's bytes are a start token (FF DD): a header could begin there, cutting this packet short,
    # so the packet is complete only once that header's 64 bytes have come (62 of the next packet here), or the
    # stream or datagram ends
    values = _values(180)
    values[-1] = np.frombuffer(b"\x00\x00\xff\xdd", dtype="<f4")[0]
    held = an.encode_bvh_binary(values, 0, "A", 1)
    assert held[-2:] == b"\xff\xdd"
    nxt = an.encode_bvh_binary(_values(180, 1), 0, "A", 2)
    dec = an.StreamDecoder()
    assert dec.feed(held) == [] and dec.buffered == len(held)
    assert _ids(dec.feed(nxt[:61])) == []  # the candidate header's bytes are not all in yet
    assert _ids(dec.feed(nxt[61:])) == [("bvh", 0, 1), ("bvh", 0, 2)]
    assert _ids(dec.flush()) == [] and dec.buffered == 0
    dec = an.StreamDecoder()
    assert dec.feed(held) == [] and _ids(dec.flush()) == [("bvh", 0, 1)]  # the stream ended: nothing could cut it
    assert _ids(an.StreamDecoder().decode_datagram(held)) == [("bvh", 0, 1)]
    np.testing.assert_array_equal(an.StreamDecoder().decode_datagram(held)[0].values, values)


@settings(max_examples=80, deadline=None)
@given(
    parts=st.lists(st.tuples(st.sampled_from(["bvh", "calc", "cut", "garbage", "wrong"]), st.integers(0, 10_000)), min_size=1, max_size=12),
    cuts=st.lists(st.integers(min_value=0, max_value=100_000), max_size=30),
)
# found by a fresh clone's run: a header in the garbage began in the last byte of a cut packet, which the whole
# stream saw and a chunk ending before that header's 64 bytes did not
@example(parts=[("bvh", 0), ("garbage", 1316), ("cut", 183), ("garbage", 237), ("garbage", 1499), ("bvh", 0)], cuts=[1746])
def test_damaged_stream_in_random_chunks_decodes_like_the_whole(parts: list[tuple[str, int]], cuts: list[int]) -> None:
    chunks = []
    for i, (what, seed) in enumerate(parts):
        if what == "bvh":
            chunks.append(an.encode_bvh_binary(_values(180, seed), 0, "A", i))
        elif what == "calc":
            chunks.append(an.encode_calc_binary(_values(338, seed), 1, "B", i))
        elif what == "cut":
            chunks.append(an.encode_bvh_binary(_values(180, seed), 0, "A", i)[: 64 + seed % 700])
        elif what == "wrong":
            chunks.append(an.encode_bvh_binary(_values(100 + seed % 50, seed), 0, "A", i))
        else:
            chunks.append(np.random.default_rng(seed).integers(0, 256, seed % 300, dtype=np.uint8).tobytes())
    data = b"".join(chunks)
    whole = an.StreamDecoder()
    want = _ids(whole.feed(data) + whole.flush())
    bounds = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    dec = an.StreamDecoder()
    got: list[an.AxisPacket] = []
    for a, b in zip(bounds, bounds[1:]):
        got += dec.feed(data[a:b])
    got += dec.flush()
    assert _ids(got) == want
    assert dec.counters() == whole.counters() and dec.buffered == whole.buffered
    good = [(k, 0 if k == "bvh" else 1, i) for i, (k, _s) in enumerate(parts) if k in ("bvh", "calc")]
    assert set(good) <= set(want)  # every intact packet survives the damage around it

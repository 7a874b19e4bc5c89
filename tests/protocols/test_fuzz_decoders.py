"""Property-based tests of every decoder: random bytes and mutations of the project's own valid encodings.

Each decoder must turn any input into a value, a typed error
(:class:`~axisbridge.errors.ProtocolError`, ``SensorPacketError``,
``FormatError`` and their subclasses) or a counted skip; any other exception
fails the test. Mutations: bit flips, byte overwrites, truncations,
insertions, short heads, duplicated and deleted spans, and huge counts (0xFF
runs) at any offset. The example counts are sized so that the whole file runs in well
under 40 s on the project's 2-core machine; the per-example deadlines only
catch a decoder that is slower by orders of magnitude (a quadratic scan).
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Mapping
from pathlib import Path

import msgpack
import numpy as np
import pytest
from _mutations import OPS, mutate
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from axisbridge.errors import BvhFormatError, CalcFormatError, CsvFormatError, ProtocolError, SensorPacketError
from axisbridge.formats.bvh import format_bvh, read_bvh
from axisbridge.formats.calc import read_calc, write_calc
from axisbridge.formats.csv import read_csv, write_csv
from axisbridge.limits import MAX_AVATAR_INDEX
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.protocols import axis_neuron as an
from axisbridge.protocols import payload as pl
from axisbridge.protocols.cobs import cobs_decode, cobs_encode
from axisbridge.protocols.crc import Crc8, crc32c, make_crc8
from axisbridge.protocols.regroup import FrameAssembler
from axisbridge.protocols.sensor_packet import (
    HEADER,
    MAGIC,
    MAX_RECORDS,
    PacketDecoder,
    SensorPacket,
    SensorRecord,
    decode_datagram,
    decode_datagram_packets,
    decode_frame,
    decode_payload,
    encode_packet,
    encode_payload,
)
from axisbridge.protocols.suit_frame import END, HEADER_BYTES, MIN_FRAME_BYTES, START, SuitFrameDecoder, encode_suit_frame
from axisbridge.sensors.transport import UdpTransport
from axisbridge.take import Take

SKEL = axis_neuron_skeleton(name="alice")
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # a decoder must not warn about hostile input either
FAST = settings(max_examples=120, deadline=5000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SLOW = settings(max_examples=40, deadline=10000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ------------------------------------------------------------------ mutations
mutation_ops = st.lists(
    st.tuples(st.sampled_from(OPS), st.integers(0, 1 << 20), st.integers(0, 1 << 16), st.binary(max_size=24)), max_size=5
)


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` split at the positions ``cuts`` (modulo its length)."""
    bounds = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(bounds, bounds[1:])]


cut_lists = st.lists(st.integers(0, 1 << 20), max_size=12)

# ------------------------------------------------------------------ sensor packets (COBS, CRC-32C)


def sensor_packet(seed: int) -> SensorPacket:
    rng = np.random.default_rng(seed)
    ids = rng.choice(256, size=int(rng.integers(0, MAX_RECORDS + 1)), replace=False)
    records = []
    for mid in ids:
        mag = rng.normal(size=3) * 50 if rng.random() < 0.5 else None
        quat = rng.normal(size=4) if rng.random() < 0.5 else None
        records.append(SensorRecord(int(mid), rng.normal(size=3), rng.normal(size=3) * 5, mag, quat))
    return SensorPacket(
        1, int(rng.integers(0, 1 << 16)), int(rng.integers(0, 1 << 32)), int(rng.integers(0, 1 << 63)), records, int(rng.integers(0, 2))
    )


def refit_crc(payload: bytes) -> bytes:
    """A COBS frame of ``payload`` with its last 4 bytes replaced by the CRC-32C of the rest: damage past the CRC."""
    body = payload[:-4] if len(payload) >= 4 else payload
    return b"\x00" + cobs_encode(body + crc32c(body).to_bytes(4, "little")) + b"\x00"


def check_sensor_packets(packets: list[SensorPacket]) -> None:
    for p in packets:
        assert isinstance(p, SensorPacket) and len(p.records) <= MAX_RECORDS
        assert len({r.module_id for r in p.records}) == len(p.records)
        for r in p.records:
            assert r.accel.shape == (3,) and r.gyro.shape == (3,) and np.isfinite(r.accel).all() and np.isfinite(r.gyro).all()


@FAST
@given(seeds=st.lists(st.integers(0, 10**6), min_size=1, max_size=4), ops=mutation_ops, fix_crc=st.booleans(), cuts=cut_lists)
def test_sensor_stream_decoder_counts_every_fault(seeds: list[int], ops: list, fix_crc: bool, cuts: list[int]) -> None:
    frames = [encode_packet(sensor_packet(s)) for s in seeds]
    if fix_crc:  # the mutation lands inside a frame whose CRC is then made right: the header and record parser see it
        frames[0] = refit_crc(mutate(encode_payload(sensor_packet(seeds[0])), ops))
    else:
        frames[0] = mutate(frames[0], ops)
    data = b"".join(frames)
    dec = PacketDecoder()
    got: list[SensorPacket] = []
    for piece in chunked(data, cuts):
        got += dec.feed(piece)
    got += dec.end_frame()
    check_sensor_packets(got)
    assert dec.packets == len(got) and all(isinstance(v, int) and v >= 0 for v in dec.counters.values())
    assert dec.skipped_bytes <= len(data)
    # the intact packets after the damaged one all come through
    assert len(got) >= len(seeds) - 1
    datagram = PacketDecoder()
    check_sensor_packets(datagram.feed_datagram(data))


def header_and_records(count: int, flags: int, records: bytes) -> bytes:
    """A frame with a valid CRC whose header announces ``count`` records and carries ``records`` bytes after it."""
    header = HEADER.pack(MAGIC, 1, flags, 1, count, 0, 7, 1000)
    return refit_crc(header + records + b"\0\0\0\0")


@FAST
@given(
    data=st.binary(max_size=2500)
    | st.builds(lambda s, ops: mutate(encode_packet(sensor_packet(s)), ops), st.integers(0, 10**6), mutation_ops)
    | st.builds(lambda s, ops: refit_crc(mutate(encode_payload(sensor_packet(s)), ops)), st.integers(0, 10**6), mutation_ops)
    | st.builds(header_and_records, st.integers(0, 255), st.integers(0, 255), st.binary(max_size=120))
)
def test_sensor_datagram_decoders_raise_only_sensor_packet_errors(data: bytes) -> None:
    for decode in (decode_datagram, decode_datagram_packets):
        try:
            out = decode(data)
        except SensorPacketError as err:
            assert "\n" not in str(err) and (err.offset is None or 0 <= err.offset <= len(data))
        else:
            check_sensor_packets(out if isinstance(out, list) else [out])
    frame = data.strip(b"\x00").split(b"\x00")[0]
    for attempt in (lambda: decode_frame(frame), lambda: decode_payload(cobs_decode(frame))):
        try:
            check_sensor_packets([attempt()])
        except SensorPacketError:
            pass


@FAST
@given(data=st.binary(max_size=1200))
def test_cobs_round_trip_and_any_bytes_decode_or_raise(data: bytes) -> None:
    enc = cobs_encode(data)
    assert 0 not in enc and cobs_decode(enc) == data
    try:
        out = cobs_decode(data)
    except SensorPacketError as err:
        assert err.offset is not None and 0 <= err.offset < max(1, len(data))
    else:
        assert isinstance(out, bytes)


@FAST
@given(seqs=st.lists(st.tuples(st.integers(0, 3), st.integers(0, (1 << 32) - 1)), max_size=30))
def test_sensor_transport_sequence_tracking_counts_only(seqs: list[tuple[int, int]]) -> None:
    transport = UdpTransport("127.0.0.1", 0)  # not started: only its packet bookkeeping is exercised
    for suit, seq in seqs:
        transport._track(SensorPacket(1, suit, seq, 0, []))
    assert all(isinstance(v, int) and v >= 0 for v in transport.counters.values())


# ------------------------------------------------------------------ CRC-8 span keys


@FAST
@given(
    poly=st.integers(0, 255),
    init=st.integers(0, 255),
    xorout=st.integers(0, 255),
    data=st.binary(min_size=1, max_size=40),
    planted=st.lists(st.tuples(st.integers(0, 39), st.integers(0, 39)), max_size=4),
)
def test_crc8_span_keys_say_exactly_which_spans_end_in_their_crc(
    poly: int, init: int, xorout: int, data: bytes, planted: list[tuple[int, int]]
) -> None:
    crc = Crc8(poly, init, xorout)
    buf = bytearray(data)
    for p, e in planted:  # make some spans end in their own CRC
        p, e = p % len(buf), e % len(buf)
        if p < e:
            buf[e] = crc(bytes(buf[p:e]))
    start, end = crc.span_keys(bytes(buf))
    for p in range(len(buf)):
        for e in range(p + 1, len(buf)):
            assert (crc(bytes(buf[p:e])) == buf[e]) == (end[e] == start[p])


# ------------------------------------------------------------------ suit frames


def reference_suit_decode(
    chunks: list[bytes], final: bool, crc_check: Callable[[bytes], int] | None, max_frame: int, lengths: Mapping[int, int]
) -> tuple[list[bytes], dict[str, int]]:
    """The frame search as specified in suit_frame's docstring, one candidate start and end at a time (quadratic)."""
    buf = bytearray()
    frames: list[bytes] = []
    c = {"frames": 0, "framing_errors": 0, "crc_errors": 0, "skipped_bytes": 0}

    def skip(n: int) -> None:
        c["skipped_bytes"] += n
        del buf[:n]

    def crc_ok(n: int) -> bool:
        return crc_check is None or crc_check(bytes(buf[: n - 2])) == buf[n - 2]

    def variable_end() -> int | None:
        j = buf.find(END, MIN_FRAME_BYTES - 1)
        while 0 <= j < min(len(buf), max_frame):
            n = j + 1
            if n < len(buf):
                if buf[n] == START and crc_ok(n):
                    return n
            elif final:
                if crc_ok(n):
                    return n
            else:
                return None
            j = buf.find(END, n)
        return -1 if final and len(buf) <= max_frame else None

    for chunk in chunks:
        buf += chunk
        while True:
            i = buf.find(START)
            if i < 0:
                skip(len(buf))
                break
            skip(i)
            if len(buf) < MIN_FRAME_BYTES:
                break
            length = lengths.get(buf[1])
            if length is not None:
                n = HEADER_BYTES + length + 2
                if len(buf) < n:
                    break
                if buf[n - 1] != END:
                    c["framing_errors"] += 1
                    skip(1)
                elif not crc_ok(n):
                    c["crc_errors"] += 1
                    skip(n)
                else:
                    frames.append(bytes(buf[:n]))
                    del buf[:n]
                continue
            end = variable_end()
            if end is None:
                if len(buf) > max_frame:
                    c["framing_errors"] += 1
                    skip(1)
                    continue
                break
            if end < 0:
                c["framing_errors"] += 1
                skip(1)
                continue
            frames.append(bytes(buf[:end]))
            del buf[:end]
        if final and buf:
            c["framing_errors"] += 1
            skip(len(buf))
    c["frames"] = len(frames)
    return frames, c


def _suit_piece(kind: int, a: int, payload: bytes, poly: int) -> bytes:
    crc = make_crc8(poly)
    if kind == 0:
        return encode_suit_frame(0x09, a & 0xFF, 0x01, 0xC0, (payload * 31)[:31].ljust(31, b"\x00"), crc_check=crc)
    if kind == 1:
        return encode_suit_frame((a % 8) or 1, a & 0xFF, 0xA0, 0xC0, payload, crc_check=crc)
    if kind == 2:
        return bytes(b & 0x03 | 0xFC for b in payload)  # only 0xFC..0xFF: starts and ends everywhere
    return payload


suit_pieces = st.lists(st.builds(_suit_piece, st.integers(0, 3), st.integers(0, 255), st.binary(max_size=70), st.just(0x07)), max_size=10)


@FAST
@given(
    pieces=suit_pieces,
    ops=mutation_ops,
    cuts=cut_lists,
    crc=st.sampled_from([None, 0x07, 0x1D, 0x06, 0x00]),
    max_frame=st.sampled_from([16, 64, 512]),
)
def test_suit_decoder_datagrams_match_the_specified_search(
    pieces: list[bytes], ops: list, cuts: list[int], crc: int | None, max_frame: int
) -> None:
    data = mutate(b"".join(pieces), ops)
    chunks = chunked(data, cuts)
    check = None if crc is None else make_crc8(crc)
    dec = SuitFrameDecoder(crc_check=check, max_frame_bytes=max_frame)
    got = [f.raw for chunk in chunks for f in dec.feed_datagram(chunk)]
    want, counters = reference_suit_decode(chunks, True, check, max_frame, {0x09: 31})
    assert got == want and dec.counters == counters
    assert sum(map(len, got)) + dec.skipped_bytes == len(data)  # every byte is a frame's or skipped
    assert all(f[0] == START and f[-1] == END for f in got)


@FAST
@given(
    pieces=suit_pieces, ops=mutation_ops, cuts=cut_lists, crc=st.sampled_from([None, 0x07, 0x06]), max_frame=st.sampled_from([16, 64, 512])
)
def test_suit_decoder_stream_matches_the_specified_search(
    pieces: list[bytes], ops: list, cuts: list[int], crc: int | None, max_frame: int
) -> None:
    data = mutate(b"".join(pieces), ops)
    chunks = chunked(data, cuts)
    check = None if crc is None else make_crc8(crc)
    dec = SuitFrameDecoder(crc_check=check, max_frame_bytes=max_frame)
    got = [f.raw for chunk in chunks for f in dec.feed(chunk)]
    want, counters = reference_suit_decode(chunks, False, check, max_frame, {0x09: 31})
    assert got == want and dec.counters == counters
    # a plain CRC function (not a Crc8) takes the candidate-by-candidate path: the same frames
    if check is not None:
        plain = SuitFrameDecoder(crc_check=lambda b: check(b), max_frame_bytes=max_frame)
        assert [f.raw for chunk in chunks for f in plain.feed(chunk)] == got and plain.counters == counters


@SLOW
@given(pieces=st.lists(st.sampled_from([b"\xfd", b"\xfe", b"\xfd\xfe", b"\xfe\xfd", b"\x00"]), min_size=200, max_size=3000))
def test_suit_decoder_crc_work_is_linear_in_the_input(pieces: list[bytes]) -> None:
    data = b"".join(pieces)

    class Counting(Crc8):
        crc_bytes = 0

        def __call__(self, b: bytes | bytearray | memoryview) -> int:
            Counting.crc_bytes += len(b)
            return super().__call__(b)

        def span_keys(self, b: bytes | bytearray | memoryview) -> tuple[np.ndarray, np.ndarray]:
            Counting.crc_bytes += len(b)
            return super().span_keys(b)

    dec = SuitFrameDecoder(crc_check=Counting(0x07))
    frames = dec.feed_datagram(data)
    # one pass for the keys, one CRC per frame kept (each at most max_frame_bytes, frames do not overlap)
    assert Counting.crc_bytes <= len(data) + sum(len(f.raw) for f in frames) + len(data)


# ------------------------------------------------------------------ Axis Neuron binary and string


def _values(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-180, 180, n)


def axis_binary(kind: int, seed: int) -> bytes:
    if kind == 0:
        return an.encode_bvh_binary(_values(180, seed), seed % 3, f"av{seed % 3}", seed)
    if kind == 1:
        return an.encode_bvh_binary(_values(360, seed), 1, "disp", seed, with_disp=True, with_reference=True)
    if kind == 2:
        return an.encode_calc_binary(_values(338, seed), 0, "c", seed)
    return an.encode_calc_binary(_values(946, seed), 2, "c59", seed)


def check_axis_packets(packets: list[an.AxisPacket], dec: an.StreamDecoder | an.StringStreamDecoder) -> None:
    for p in packets:
        assert isinstance(p, an.AxisPacket) and p.kind in ("bvh", "calc")
        assert 0 <= p.avatar_index <= MAX_AVATAR_INDEX and isinstance(p.avatar_name, str) and np.isfinite(p.values).all()
        if p.kind == "bvh":
            assert p.values.size == an.bvh_value_count(59, p.with_disp, p.with_reference)
        else:
            an.calc_layout(p.values.size)
    counters = dec.counters()
    assert counters["packets"] >= len(packets) and all(isinstance(v, int) and v >= 0 for v in counters.values())


@FAST
@given(
    parts=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**6)), min_size=1, max_size=5),
    ops=mutation_ops,
    cuts=cut_lists,
    noise=st.binary(max_size=300),
)
def test_axis_binary_stream_decoder_never_raises(parts: list[tuple[int, int]], ops: list, cuts: list[int], noise: bytes) -> None:
    data = mutate(b"".join(axis_binary(k, s) for k, s in parts), ops) + noise
    dec = an.StreamDecoder()
    got = [p for chunk in chunked(data, cuts) for p in dec.feed(chunk)] + dec.flush()
    check_axis_packets(got, dec)
    udp = an.StreamDecoder()
    check_axis_packets(udp.decode_datagram(data), udp)
    assert udp.buffered == 0
    try:
        p = an.decode_binary(data)
    except ProtocolError:
        pass
    else:
        assert isinstance(p, an.AxisPacket)


def axis_text(kind: int, seed: int) -> bytes:
    if kind == 0:
        return an.encode_string(_values(180, seed), seed % 4, f"avatar{seed % 4}")
    if kind == 1:
        return an.encode_string(_values(354, seed), 1, "disp")
    if kind == 2:
        return an.encode_calc_line(_values(338, seed))
    return an.encode_string(_values(946, seed), 0, "calc")


_TOKENS = [
    b" ",
    b"||",
    b"|",
    b"\n",
    b"\r\n",
    b"9" * 5000,
    b"4294967296",
    b"4294967295",
    b"-1",
    b"nan",
    b"inf",
    b"1e999",
    b"\xff\xfe",
    b"0x10",
    b"1_0",
]


@FAST
@given(
    parts=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**6)), min_size=1, max_size=4),
    ops=mutation_ops,
    cuts=cut_lists,
    inserts=st.lists(st.tuples(st.integers(0, 1 << 20), st.sampled_from(_TOKENS)), max_size=3),
    kind=st.sampled_from(["bvh", "calc"]),
    prefixed=st.sampled_from([None, True, False]),
)
def test_axis_string_decoder_never_raises(
    parts: list[tuple[int, int]], ops: list, cuts: list[int], inserts: list[tuple[int, bytes]], kind: str, prefixed: bool | None
) -> None:
    data = mutate(b"".join(axis_text(k, s) for k, s in parts), ops + [("insert", a, 0, t) for a, t in inserts])
    dec = an.StringStreamDecoder(kind, prefixed=prefixed)  # type: ignore[arg-type]
    got = [p for chunk in chunked(data, cuts) for p in dec.feed(chunk)] + dec.flush()
    check_axis_packets(got, dec)
    assert all(p.kind == kind for p in got)
    udp = an.StringStreamDecoder(kind, prefixed=prefixed)  # type: ignore[arg-type]
    check_axis_packets(udp.decode_datagram(data), udp)


@FAST
@given(seed=st.integers(0, 10**6), garbage=st.lists(st.binary(min_size=1, max_size=40), min_size=1, max_size=4))
def test_axis_string_frames_survive_garbage_glued_in_front(seed: int, garbage: list[bytes]) -> None:
    frames = [an.encode_string(_values(180, seed + i), i % 2, f"avatar{i % 2}") for i in range(len(garbage) + 1)]
    stream = frames[0] + b"".join(g + f for g, f in zip(garbage, frames[1:]))
    dec = an.StringStreamDecoder("bvh")
    got = dec.feed(stream) + dec.flush()
    assert len(got) == len(frames)
    assert [p.avatar_name for p in got] == [f"avatar{i % 2}" for i in range(len(frames))]


# ------------------------------------------------------------------ msgpack payloads and their assembly


def _payloads(frame: int) -> dict[str, bytes]:
    rng = np.random.default_rng(frame)
    calc = CalcData(
        CALC_BONES_21,
        rng.normal(size=(1, 21, 3)),
        rng.normal(size=(1, 21, 3)),
        rng.normal(size=(1, 21, 4)),
        rng.normal(size=(1, 21, 3)),
        rng.normal(size=(1, 21, 3)),
        np.array([[1.0, 0.0]]),
        1 / 120,
    )
    f = Frame("alice", SKEL, frame, frame / 120, 1_700_000_000_000_000_000 + frame, rng.uniform(-90, 90, SKEL.n_channels), calc)
    return {
        "skeleton": pl.finish(pl.encode_skeleton("alice", SKEL, CALC_BONES_21, frame, frame, f.t, f.stamp_ns, 1 / 120), 1),
        "bvh": pl.finish(pl.encode_bvh(f, frame), 2),
        "calc": pl.finish(pl.encode_calc(f, frame), 3),
    }


GOOD = _payloads(3)
INFO = pl.skeleton_from_payload(pl.decode(GOOD["skeleton"]))

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=6) | st.binary(max_size=24),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=12,
)


def structurally_mutated(kind: str, edits: list[tuple[int, object]], drops: list[int]) -> bytes:
    d = msgpack.unpackb(GOOD[kind], raw=False)
    keys = list(d)
    for k, value in edits:
        d[keys[k % len(keys)] if k < 1000 else f"extra{k}"] = value
    for k in drops:
        d.pop(keys[k % len(keys)], None)
    return msgpack.packb(d, use_bin_type=True)


def check_frame(frame: Frame) -> None:
    assert type(frame.actor) is str and type(frame.frame) is int and type(frame.stamp_ns) is int and math.isfinite(frame.t)
    assert frame.values is None or (frame.values.shape == (frame.skeleton.n_channels,) and np.isfinite(frame.values).all())
    assert frame.calc is None or frame.calc.n_bones <= max(len(INFO.calc_bones), frame.skeleton.n_joints)


def decode_any(kind: str, payload: bytes) -> None:
    """Decode ``payload`` all the way to a skeleton or a frame; only ProtocolError may come out."""
    try:
        d = pl.decode(payload)
        if kind == "skeleton":
            assert isinstance(pl.skeleton_from_payload(d).skeleton, Skeleton)
        elif kind == "bvh":
            check_frame(pl.frame_from_payloads(INFO, bvh=d))
        else:
            check_frame(pl.frame_from_payloads(INFO, calc=d))
            check_frame(pl.frame_from_payloads(INFO, bvh=pl.decode(GOOD["bvh"]), calc=d))
    except ProtocolError as err:
        assert "\n" not in str(err)


@FAST
@given(kind=st.sampled_from(["skeleton", "bvh", "calc"]), ops=mutation_ops)
def test_payload_byte_mutations_decode_or_raise_protocol_error(kind: str, ops: list) -> None:
    decode_any(kind, mutate(GOOD[kind], ops))


@FAST
@given(
    kind=st.sampled_from(["skeleton", "bvh", "calc"]),
    edits=st.lists(st.tuples(st.integers(0, 1100), msgpack_values), max_size=4),
    drops=st.lists(st.integers(0, 30), max_size=2),
)
def test_payload_fields_of_any_type_decode_or_raise_protocol_error(kind: str, edits: list[tuple[int, object]], drops: list[int]) -> None:
    decode_any(kind, structurally_mutated(kind, edits, drops))


@FAST
@given(data=st.binary(max_size=300) | st.builds(msgpack.packb, msgpack_values))
def test_payload_decode_of_any_bytes(data: bytes) -> None:
    for kind in ("skeleton", "bvh", "calc"):
        decode_any(kind, data)


message = st.tuples(
    st.sampled_from(["skeleton", "bvh", "calc", "status", "other"]),
    st.sampled_from(["alice", "bob", ""]),
    st.sampled_from(["good", "bytes", "fields"]),
    mutation_ops,
    st.lists(st.tuples(st.integers(0, 1100), msgpack_values), max_size=2),
)


@FAST
@given(messages=st.lists(message, max_size=12), eager=st.booleans())
def test_frame_assembler_never_raises_and_still_assembles(messages: list, eager: bool) -> None:
    asm = FrameAssembler(eager=eager)
    out: list[tuple[Frame, int]] = []
    for kind, actor, how, ops, edits in messages:
        base = GOOD.get(kind, GOOD["bvh"])
        payload = (
            base
            if how == "good"
            else mutate(base, ops)
            if how == "bytes"
            else structurally_mutated(kind if kind in GOOD else "bvh", edits, [])
        )
        out += asm.feed(f"{kind}/{actor}" if actor or kind != "status" else kind, payload)
    out += asm.flush()
    for frame, _log in out:
        check_frame(frame)
    later = _payloads(9)
    got = (
        asm.feed("skeleton/alice", later["skeleton"])
        + asm.feed("bvh/alice", later["bvh"])
        + asm.feed("calc/alice", later["calc"])
        + asm.flush()
    )
    assert [f.frame for f, _ in got] == [9]
    assert all(isinstance(v, int) and v >= 0 for v in asm.counters.values())
    msgpack.packb(asm.counters)  # the hub publishes them in its status: they must stay encodable


# ------------------------------------------------------------------ text files: BVH, calc, CSV


def _small_take() -> Take:
    sk = Skeleton(
        ("Hips", "Spine", "Head"),
        (-1, 0, 1),
        np.array([[0, 90, 0], [0, 10, 0], [0, 20, 0.5]]),
        (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"), ("Zrotation", "Xrotation", "Yrotation"), ()),
        {"Head": np.array([0, 5, 0])},
        "small",
    )
    motion = np.round(np.random.default_rng(0).uniform(-90, 90, (4, 9)), 3)
    return Take(sk, motion, 1 / 30, "small")


BVH_TEXT = format_bvh(_small_take()).encode()
_BVH_TOKENS = [
    b"{",
    b"}",
    b"ROOT x",
    b"JOINT y",
    b"End Site",
    b"CHANNELS 7",
    b"CHANNELS 99999999999999999999",
    b"OFFSET 1e999 0 0",
    b"MOTION",
    b"Frames: 99999999999999",
    b"Frames: " + b"9" * 5000,
    b"Frame Time: 0",
    b"nan",
    b"\x00",
    b"\xef\xbb\xbf",
    b"\r",
    b"\t",
]


@FAST
@given(ops=mutation_ops, inserts=st.lists(st.tuples(st.integers(0, 1 << 20), st.sampled_from(_BVH_TOKENS)), max_size=3))
def test_bvh_reader_returns_a_take_or_a_bvh_format_error(ops: list, inserts: list[tuple[int, bytes]]) -> None:
    data = mutate(BVH_TEXT, ops + [("insert", a, 0, b" " + t + b" ") for a, t in inserts])
    try:
        take = read_bvh(io.BytesIO(data))
    except BvhFormatError as err:
        assert err.line is None or err.line >= 0
        assert "\n" not in str(err)
    else:
        assert take.motion.shape == (take.n_frames, take.skeleton.n_channels) and np.isfinite(take.motion).all()


@FAST
@given(data=st.binary(max_size=400))
def test_bvh_reader_on_random_bytes(data: bytes) -> None:
    with pytest.raises(BvhFormatError):
        read_bvh(io.BytesIO(b"HIERARCHY\n" + data if data[:1] == b"H" else data))


def _small_calc() -> CalcData:
    rng = np.random.default_rng(1)
    q = rng.normal(size=(3, 21, 4))
    return CalcData(
        CALC_BONES_21,
        np.round(rng.normal(size=(3, 21, 3)), 4),
        np.round(rng.normal(size=(3, 21, 3)), 4),
        np.round(q, 4),
        np.round(rng.normal(size=(3, 21, 3)), 4),
        np.round(rng.normal(size=(3, 21, 3)), 4),
        np.zeros((3, 2)),
        1 / 120,
    )


@pytest.fixture(scope="module")
def texts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes | Path]:
    folder = tmp_path_factory.mktemp("fuzz")
    write_calc(_small_calc(), folder / "good.calc")
    write_csv(_small_take(), folder / "good.csv")
    return {"calc": (folder / "good.calc").read_bytes(), "csv": (folder / "good.csv").read_bytes(), "dir": folder}


_CALC_TOKENS = [
    b"99999999-X-x",
    b"9999-X-x",
    b"00000000000000000001-X-x",
    b"0" * 5000 + b"1-X-x",
    b"\xd9\xa3-X-x",
    b"01-Q-w",
    b"contactL",
    b"bones:\t59",
    b"bone-names:\tA\tB",
    b"origin:\t1\t2",
    b"frame-time:\t-1",
    b"1e999",
    b"nan",
    b"\t\t",
    b"\n",
]


@FAST
@given(ops=mutation_ops, inserts=st.lists(st.tuples(st.integers(0, 1 << 20), st.sampled_from(_CALC_TOKENS)), max_size=3))
def test_calc_reader_returns_calc_data_or_a_calc_format_error(texts: dict, ops: list, inserts: list[tuple[int, bytes]]) -> None:
    path = texts["dir"] / "mutated.calc"
    path.write_bytes(mutate(texts["calc"], ops + [("insert", a, 0, b"\t" + t) for a, t in inserts]))
    try:
        calc = read_calc(path)
    except CalcFormatError as err:
        assert err.path == str(path) and "\n" not in str(err)
    else:
        assert calc.n_bones in (21, 59) and np.isfinite(calc.X).all()


@FAST
@given(ops=mutation_ops)
def test_csv_reader_returns_a_take_or_a_csv_format_error(texts: dict, ops: list) -> None:
    path = texts["dir"] / "mutated.csv"
    path.write_bytes(mutate(texts["csv"], ops))
    try:
        take = read_csv(path, _small_take().skeleton)
    except CsvFormatError as err:
        assert err.path == str(path) and "\n" not in str(err)
    else:
        assert take.motion.shape[1] == 9 and np.isfinite(take.motion).all()

"""Inputs that used to stop ``axisbridge serve`` or block its loop, each now a typed fault or a counted skip.

One test per reproduction of issue 19 (the decoders), on the decoder itself;
``tests/test_hostile_hub.py`` sends the network ones through a running hub.
Counts a hostile input announces must be refused before anything is
allocated for them: those tests run the decoder in a child process whose
address space is capped at 1 GiB, so that the allocation fails there (a
MemoryError) instead of exhausting the machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import msgpack
import numpy as np
import pytest
from _hostile import calc_frame_payloads, empty_record_datagram, with_field
from _paths import ROOT

from axisbridge.errors import BvhFormatError, CalcFormatError, ProtocolError, SensorPacketError
from axisbridge.formats.bvh import parse_bvh, read_bvh
from axisbridge.formats.calc import read_calc
from axisbridge.limits import MAX_AVATAR_INDEX, MAX_JOINTS
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.protocols import axis_neuron as an
from axisbridge.protocols import payload as pl
from axisbridge.protocols.crc import make_crc8
from axisbridge.protocols.regroup import FrameAssembler
from axisbridge.protocols.sensor_packet import PacketDecoder, SensorPacket, SensorRecord, decode_datagram, encode_packet
from axisbridge.protocols.suit_frame import SuitFrameDecoder, encode_suit_frame
from axisbridge.take import Take
from axisbridge_simulator import AxisNeuronSimulator

SKEL = axis_neuron_skeleton(name="alice")
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # a decoder must not warn about hostile input either


def run_capped(code: str, mem_mib: int = 1024) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a child Python whose address space is capped (RLIMIT_AS) at ``mem_mib`` MiB."""
    prologue = f"import resource; resource.setrlimit(resource.RLIMIT_AS, ({mem_mib << 20}, {mem_mib << 20}))\n"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", prologue + textwrap.dedent(code)], capture_output=True, text=True, timeout=100, env=env, cwd=ROOT
    )


# ---------------------------------------------------------------- 1: sensor packet


def good_sensor_packet(seq: int) -> bytes:
    return encode_packet(SensorPacket(1, 7, seq, 1000 + seq, [SensorRecord(0x01, np.array([0.0, 0.0, 1.0]), np.zeros(3))]))


def test_sensor_datagram_announcing_a_record_without_its_bytes_is_a_bad_packet() -> None:
    dg = empty_record_datagram()
    assert len(dg) == 27
    with pytest.raises(SensorPacketError) as info:
        decode_datagram(dg)
    assert info.value.offset == 1 and "record 0" in str(info.value) and str(info.value).startswith("at byte 1: ")
    dec = PacketDecoder()
    assert dec.feed_datagram(dg) == []
    assert dec.bad_packets == 1 and dec.skipped_bytes == 25 and dec.packets == 0
    assert [p.sequence for p in dec.feed_datagram(good_sensor_packet(6))] == [6]
    assert [p.sequence for p in dec.feed(dg + good_sensor_packet(7))] == [7]  # the same in a byte stream
    assert dec.bad_packets == 2


# ---------------------------------------------------------------- 2: payloads


def _frames(assembler: FrameAssembler, messages: list[tuple[str, bytes]]) -> list[int]:
    out = []
    for topic, payload in messages:
        out += [f.frame for f, _ in assembler.feed(topic, payload)]
    return out + [f.frame for f, _ in assembler.flush()]


def test_bvh_payload_with_a_string_t_is_a_bad_message() -> None:
    good, nxt = calc_frame_payloads(3), calc_frame_payloads(4)
    hostile = with_field(good["bvh"], "t", "x")
    with pytest.raises(ProtocolError, match="field 't'"):
        pl.decode(hostile)
    asm = FrameAssembler()
    got = _frames(
        asm, [("skeleton/alice", good["skeleton"]), ("bvh/alice", hostile), ("bvh/alice", nxt["bvh"]), ("calc/alice", nxt["calc"])]
    )
    assert got == [4] and asm.counters["bad_messages"] == 1


# every msgpack type, nesting and size a field might hold
HOSTILE_VALUES: list[object] = [
    "x",
    "",
    b"\x00\xff",
    None,
    True,
    False,
    0,
    -1,
    2**64 - 1,
    -(2**63),
    1.5,
    float("inf"),
    float("-inf"),
    float("nan"),
    [],
    [1, "a"],
    [[1.0, 2.0, 3.0]],
    [[[[[[]]]]]],
    {"a": 1},
    {"Hips": [1, 2]},
    ["Hips"] * 5000,
    "9" * 5000,
    msgpack.ExtType(5, b"x"),
    [float("inf")] * 3,
    [None, None],
    [True, False],
]


@pytest.mark.parametrize("kind", ["skeleton", "bvh", "calc"])
def test_any_type_in_any_field_is_a_protocol_error_or_a_value(kind: str) -> None:
    good = calc_frame_payloads(3)
    info = pl.skeleton_from_payload(pl.decode(good["skeleton"]))
    keys = list(msgpack.unpackb(good[kind], raw=False))
    assert len(keys) > 6
    checked = 0
    for key in keys:
        for value in HOSTILE_VALUES:
            payload = with_field(good[kind], key, value)
            try:
                d = pl.decode(payload)
                if kind == "skeleton":
                    result: object = pl.skeleton_from_payload(d)
                elif kind == "bvh":
                    result = pl.frame_from_payloads(info, bvh=d)
                else:
                    result = pl.frame_from_payloads(info, bvh=pl.decode(good["bvh"]), calc=d)
            except ProtocolError as err:
                assert str(err) and "\n" not in str(err)
                checked += 1
                continue
            if kind != "skeleton":  # a frame that was made has the contract's types
                assert type(result.actor) is str and type(result.frame) is int and type(result.stamp_ns) is int  # type: ignore[attr-defined]
                assert np.isfinite(result.t)  # type: ignore[attr-defined]
            # and the assembler takes it in stride: the next good frame still comes out
            asm = FrameAssembler()
            later = calc_frame_payloads(9)
            msgs = [
                ("skeleton/alice", good["skeleton"] if kind != "skeleton" else payload),
                (f"{kind}/alice", payload),
                ("skeleton/alice", later["skeleton"]),
                ("bvh/alice", later["bvh"]),
                ("calc/alice", later["calc"]),
            ]
            assert 9 in _frames(asm, msgs)
    assert checked > len(keys)  # most of them are refused


def test_assembler_survives_every_hostile_field() -> None:
    good = calc_frame_payloads(3)
    later = calc_frame_payloads(9)
    for kind in ("skeleton", "bvh", "calc"):
        for key in msgpack.unpackb(good[kind], raw=False):
            for value in HOSTILE_VALUES:
                asm = FrameAssembler(eager=True)
                msgs = [
                    ("skeleton/alice", good["skeleton"]),
                    (f"{kind}/alice", with_field(good[kind], key, value)),
                    ("bvh/alice", good["bvh"]),
                    ("calc/alice", good["calc"]),
                    ("skeleton/alice", later["skeleton"]),
                    ("bvh/alice", later["bvh"]),
                    ("calc/alice", later["calc"]),
                ]
                assert 9 in _frames(asm, msgs), (kind, key, value)


def test_assembler_keeps_state_for_a_bounded_number_of_actors() -> None:
    good = calc_frame_payloads(3)
    asm = FrameAssembler(max_actors=4)
    for k in range(10):
        sk = pl.finish(pl.encode_skeleton(f"a{k}", SKEL, CALC_BONES_21, 0, 0, 0.0, 1, 1 / 120), 1)
        asm.feed(f"skeleton/a{k}", sk)
        asm.feed(f"bvh/a{k}", good["bvh"])
    assert len(asm.infos) == 4 and asm.counters["too_many_actors"] == 6 and len(asm._last_seq) <= 12


def test_a_huge_seq_jump_is_a_reset_not_a_count_that_overflows_the_status() -> None:
    good = calc_frame_payloads(3)
    asm = FrameAssembler()
    asm.feed("skeleton/alice", good["skeleton"])
    for seq in (0, 2**64 - 1, 5, 2**63, 7, 9):
        asm.feed("bvh/alice", with_field(good["bvh"], "seq", seq))
    assert asm.counters["seq_resets"] == 2 and asm.counters["seq_gaps"] == 1  # 0 -> 2**64-1 and 5 -> 2**63 jump; 7 -> 9 loses 1
    pl.encode_status(0, 1, {}, {}, {}, {"source_stats": {"zmq": asm.counters}})  # what the hub publishes must encode


# ---------------------------------------------------------------- 3: a 5000-digit avatar index
@pytest.mark.parametrize("prefixed", [None, True])
def test_string_frame_with_a_5000_digit_avatar_index(prefixed: bool | None) -> None:
    values = np.arange(180) * 0.5
    good = an.encode_string(values, 0, "A")
    hostile = b"9" * 5000 + b" A " + good.split(b" ", 2)[2]
    dec = an.StringStreamDecoder("bvh", prefixed=prefixed)
    got = dec.feed(hostile + good) + dec.flush()
    assert all(0 <= p.avatar_index <= MAX_AVATAR_INDEX for p in got)
    assert got[-1].avatar_index == 0 and got[-1].avatar_name == "A"
    np.testing.assert_array_equal(got[-1].values, values)
    # the digits past the ten a u32 index can have are garbage in front of the frame: skipped and counted
    assert len(got) == 2 and got[0].avatar_index == 9_999_999_99 and dec.skipped_bytes == 5000 - 9
    assert dec.counters()["packets"] == 2


def test_non_finite_values_are_bad_packets_in_every_axis_format() -> None:
    values = np.arange(180) * 0.5
    nan = values.copy()
    nan[7] = np.nan
    for dec, bad, good in (
        (an.StreamDecoder(), an.encode_bvh_binary(nan, 0, "A", 1), an.encode_bvh_binary(values, 0, "A", 2)),
        (an.StringStreamDecoder("bvh"), an.encode_string(nan, 0, "A"), an.encode_string(values, 0, "A")),
    ):
        got = dec.feed(bad + good)
        got += dec.flush()
        assert len(got) == 1 and dec.bad_packets == 1 and "value 7" in dec.last_error
        np.testing.assert_array_equal(got[0].values, values)
    d = pl.decode(calc_frame_payloads(3)["bvh"])
    d["values"] = np.full(SKEL.n_channels, np.inf, dtype=np.float32)
    with pytest.raises(ProtocolError, match="not a finite number"):
        pl.frame_from_payloads(pl.skeleton_from_payload(pl.decode(calc_frame_payloads(3)["skeleton"])), bvh=d)


# ---------------------------------------------------------------- 4: counts allocated before they are checked
def test_calc_payload_with_2_40_bones_allocates_nothing() -> None:
    result = run_capped("""
        import msgpack
        from axisbridge.errors import ProtocolError
        from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
        from axisbridge.protocols import payload as pl
        from axisbridge.protocols.regroup import FrameAssembler
        skel = axis_neuron_skeleton(name="alice")
        sk = pl.finish(pl.encode_skeleton("alice", skel, CALC_BONES_21, 0, 0, 0.0, 1, 1 / 120), 1)
        calc = msgpack.packb({"v": 1, "actor": "alice", "seq": 0, "frame": 0, "t": 0.0, "stamp_ns": 1, "bones": 2**40}, use_bin_type=True)
        asm = FrameAssembler()
        asm.feed("skeleton/alice", sk)
        out = asm.feed("calc/alice", calc) + asm.flush()
        info = pl.skeleton_from_payload(pl.decode(sk))
        d = msgpack.unpackb(calc)
        try:
            pl.frame_from_payloads(info, calc=d)
        except ProtocolError as err:
            print("refused:", err)
        print(len(out), asm.counters)
    """)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "refused: field 'bones'" in result.stdout and "'bad_messages': 1" in result.stdout


def test_calc_payload_bones_must_fit_the_skeleton() -> None:
    good = calc_frame_payloads(3)
    info = pl.skeleton_from_payload(pl.decode(good["skeleton"]))
    d = pl.decode(good["calc"])
    d["bones"] = SKEL.n_joints + 1  # neither the 21 calc bones nor at most the 59 joints
    with pytest.raises(ProtocolError, match="bones"):
        pl.frame_from_payloads(info, calc=d)
    with pytest.raises(ProtocolError, match="bones"):
        pl.decode(with_field(good["calc"], "bones", MAX_JOINTS + 1))


def test_calc_file_whose_columns_say_bone_99999999_allocates_nothing(tmp_path: Path) -> None:
    path = tmp_path / "huge.calc"
    cols = [f"01-{q}-{c}" for q, cs in (("X", "xyz"), ("V", "xyz"), ("Q", "sxyz"), ("A", "xyz"), ("W", "xyz")) for c in cs]
    path.write_text("Zd:\t1\t0\t0\nbones:\t21\n" + "\t".join(cols + ["99999999-X-x"]) + "\n" + "\t".join(["0"] * 17) + "\n")
    result = run_capped(f"""
        from axisbridge.errors import CalcFormatError
        from axisbridge.formats.calc import read_calc
        try:
            read_calc({str(path)!r})
        except CalcFormatError as err:
            print("refused:", err)
    """)
    assert result.returncode == 0, result.stderr[-2000:]
    assert f"refused: {path}:3: column 17" in result.stdout


@pytest.mark.parametrize("column", ["0" * 5000 + "1-X-x", "9" * 5000 + "-X-x"])
def test_calc_file_bone_number_of_5000_digits_is_a_calc_format_error(tmp_path: Path, column: str) -> None:
    path = tmp_path / "digits.calc"
    cols = [f"01-{q}-{c}" for q, cs in (("X", "xyz"), ("V", "xyz"), ("Q", "sxyz"), ("A", "xyz"), ("W", "xyz")) for c in cs]
    path.write_text("bones:\t21\n" + "\t".join(cols + [column]) + "\n")
    with pytest.raises(CalcFormatError) as info:
        read_calc(path)
    assert info.value.line == 2 and "column 17" in str(info.value)


def test_calc_file_bone_numbers_are_bounded_by_the_columns(tmp_path: Path) -> None:
    path = tmp_path / "gap.calc"
    cols = [f"01-{q}-{c}" for q, cs in (("X", "xyz"), ("V", "xyz"), ("Q", "sxyz"), ("A", "xyz"), ("W", "xyz")) for c in cs]
    path.write_text("bones:\t21\n" + "\t".join(cols + ["4000-X-x"]) + "\n")
    with pytest.raises(CalcFormatError, match="bone 02 has no column 02-X-x") as info:
        read_calc(path)
    assert info.value.line == 2


# ---------------------------------------------------------------- 5: suit frames, CRC per candidate start
def test_suit_datagram_of_fd_fe_with_crc8_costs_linear_crc_work() -> None:
    class Counting(type(make_crc8(0x07))):  # type: ignore[misc]
        """The decoder's CRC-8, counting the bytes it is computed over."""

        crc_bytes = 0

        def __call__(self, data: bytes | bytearray | memoryview) -> int:
            Counting.crc_bytes += len(data)
            return super().__call__(data)

        def span_keys(self, data: bytes | bytearray | memoryview) -> tuple[np.ndarray, np.ndarray]:
            Counting.crc_bytes += len(data)
            return super().span_keys(data)

    datagram = b"\xfd\xfe" * 32753  # 65506 bytes: the largest loopback UDP datagram, rounded to pairs
    dec = SuitFrameDecoder(crc_check=Counting(0x07))
    assert dec.feed_datagram(datagram) == []
    assert dec.skipped_bytes == len(datagram) and dec.framing_errors > 0 and dec.frames == 0
    assert Counting.crc_bytes <= 2 * len(datagram)  # one pass over the datagram, not one per candidate start
    good = encode_suit_frame(0x01, 1, 0xA0, 0xC0, b"\x10\xfe\x20", crc_check=make_crc8(0x07))
    assert [f.raw for f in dec.feed_datagram(good)] == [good]


# ---------------------------------------------------------------- 6: BVH sizes
def chain_bvh(n: int) -> str:
    """A BVH of ``n`` joints in one chain, 3 channels each, one frame."""
    out = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xrotation Yrotation Zrotation"]
    for i in range(1, n):
        out += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 3 Xrotation Yrotation Zrotation"]
    out += ["}"] * n + ["MOTION", "Frames: 1", "Frame Time: 0.01", " ".join(["0"] * (3 * n))]
    return "\n".join(out) + "\n"


def test_bvh_of_100000_joints_is_refused_at_the_joint_past_the_cap() -> None:
    with pytest.raises(BvhFormatError, match=f"more than {MAX_JOINTS} joints") as info:
        parse_bvh(chain_bvh(100_000), path="big.bvh")
    assert info.value.line == 6 + 4 * (MAX_JOINTS - 1)  # the JOINT line of joint number MAX_JOINTS + 1
    assert str(info.value).startswith(f"big.bvh:{info.value.line}: ")


def test_bvh_of_the_most_joints_reads() -> None:
    take = parse_bvh(chain_bvh(MAX_JOINTS))
    assert take.skeleton.n_joints == MAX_JOINTS and take.motion.shape == (1, 3 * MAX_JOINTS)
    assert take.skeleton.parents[-1] == MAX_JOINTS - 2


def test_bvh_frames_without_channels_beyond_the_file_are_refused(tmp_path: Path) -> None:
    text = "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1000000000000\nFrame Time: 0.01\n"
    with pytest.raises(BvhFormatError, match="no channels") as info:
        parse_bvh(text)
    assert info.value.line == 8
    take = parse_bvh(text.replace("1000000000000", "3") + "\n\n\n")  # one line end per frame is enough
    assert take.n_frames == 3


def test_bvh_header_line_longer_than_the_cap_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "long.bvh"
    path.write_bytes(b"HIERARCHY\nROOT " + b"a" * (5 << 20) + b"\n{\n")
    with pytest.raises(BvhFormatError, match="line longer than") as info:
        read_bvh(path)
    assert info.value.line == 2


# ---------------------------------------------------------------- 7: string frames after garbage
def garbage_stream(seed: int, frames: int = 240, fmt: str = "string") -> tuple[bytes, list[tuple[int, str, np.ndarray]], list[bytes]]:
    """Two avatars of the simulator's take, a random garbage burst before every third frame.

    Returns the stream, the frames sent (avatar index, name, values) and the bursts.
    """
    take = Take(SKEL, np.random.default_rng(seed).uniform(-90, 90, (frames // 2, SKEL.n_channels)), 1 / 120, "walker")
    sim = AxisNeuronSimulator(take, fmt=fmt, avatars=2, bvh_port=None, calc_port=None)
    values = [sim.bvh_values(k) for k in range(2)]
    rng = np.random.default_rng(seed + 1)
    stream = bytearray()
    sent, bursts = [], []
    for i in range(frames):
        k, row = i % 2, i // 2
        if i % 3 == 1:
            burst = rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
            bursts.append(burst)
            stream += burst
        v = values[k][row]
        if fmt == "string":
            stream += an.encode_string(v, k, sim.names[k])
        else:
            stream += an.encode_bvh_binary(v, k, sim.names[k], i)
        sent.append((k, sim.names[k], v))
    return bytes(stream), sent, bursts


def _tail_of(burst: bytes) -> bytes:
    """What of a burst is glued to the next frame: the bytes after its last separator."""
    return burst.replace(b"||", b"\n").rsplit(b"\n", 1)[-1]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_string_frames_after_garbage_bursts_are_all_decoded(seed: int) -> None:
    stream, sent, bursts = garbage_stream(seed)
    dec = an.StringStreamDecoder("bvh")
    got = []
    for start in range(0, len(stream), 1000):  # a TCP stream read in pieces
        got += dec.feed(stream[start : start + 1000])
    got += dec.flush()
    assert len(got) == len(sent), dec.counters()
    # garbage ending in nothing but digits and spaces reads as part of the index: the one reading no decoder can tell
    ambiguous = {3 * j + 1 for j, b in enumerate(bursts) if _tail_of(b).strip(b"0123456789 \t\r\x0b\x0c") == b"" and _tail_of(b).strip()}
    for i, (packet, (k, name, values)) in enumerate(zip(got, sent)):
        np.testing.assert_allclose(packet.values, values, atol=5e-7)
        assert packet.avatar_name == name
        if i not in ambiguous:
            assert packet.avatar_index == k, i
    assert dec.skipped_bytes <= sum(map(len, bursts))


def test_binary_frames_after_the_same_garbage_bursts_are_all_decoded() -> None:
    stream, sent, _bursts = garbage_stream(0, fmt="binary")
    dec = an.StreamDecoder()
    got = dec.feed(stream) + dec.flush()
    assert [(p.avatar_index, p.avatar_name) for p in got] == [(k, name) for k, name, _v in sent]


def test_listen_names_a_type_confused_payload_instead_of_crashing() -> None:
    from axisbridge.cli.listen import summarize

    for topic, d in (
        ("skeleton/a", {"seq": 1, "joints": 5, "channels": "xy"}),
        ("calc/a", {"seq": 2, "X": 7, "contact": "xy"}),
        ("bvh/a", {"seq": 3, "values": "not an array", "t": "x"}),
    ):
        line = summarize(topic, d)
        assert line.startswith(topic) and "malformed payload" in line


async def test_one_stray_sensor_packet_does_not_lock_out_the_real_suit() -> None:
    """suit_id -1 takes the first suit heard: a single valid packet of another suit id must not be it."""
    from axisbridge_plugins.sources.sensors import SUIT_LOCK_PACKETS, UdpSensorSource

    src = UdpSensorSource(host="127.0.0.1", port=0)
    stray = SensorPacket(1, suit_id=66, sequence=5, timestamp_us=0, records=[SensorRecord(1, np.array([0.0, 0.0, 1.0]), np.zeros(3))])
    assert not src._lock(stray)
    real = [SensorPacket(1, suit_id=1, sequence=k, timestamp_us=k * 8333, records=stray.records) for k in range(SUIT_LOCK_PACKETS)]
    assert [src._lock(p) for p in real] == [False] * (SUIT_LOCK_PACKETS - 1) + [True] and src.suit_id == 1

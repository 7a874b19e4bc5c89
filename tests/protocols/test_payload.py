"""The msgpack payload codec (CONTRACT.md "ZeroMQ"): layout, determinism, errors."""

from __future__ import annotations

import struct

import msgpack
import numpy as np
import pytest
from _calcdata import random_calc
from hypothesis import given, settings
from hypothesis import strategies as st

from axisbridge.errors import ProtocolError
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.protocols import payload as pl

SKEL = axis_neuron_skeleton(name="alice")
STAMP = 1_700_000_000_123_456_789


def _frame(seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    return Frame("alice", SKEL, 42, 0.35, STAMP, rng.uniform(-180, 180, SKEL.n_channels), random_calc(seed=seed))


def test_finish_appends_uint64_pub_ns_as_last_key() -> None:
    body = pl.encode_bvh(_frame(), seq=7)
    payload = pl.finish(body, 5)
    assert payload == body + b"\xa6pub_ns\xcf" + struct.pack(">Q", 5)
    d = msgpack.unpackb(payload, raw=False)  # a plain msgpack reader sees a complete map
    assert list(d) == ["v", "actor", "seq", "frame", "t", "stamp_ns", "epoch", "values", "pub_ns"]
    assert d["pub_ns"] == 5 and d["seq"] == 7 and d["frame"] == 42 and d["t"] == 0.35 and d["stamp_ns"] == STAMP
    assert pl.body_of(payload) == body
    assert pl.pub_ns_of(payload) == 5


def test_bvh_values_are_little_endian_float32() -> None:
    f = _frame()
    d = pl.decode(pl.finish(pl.encode_bvh(f, 0), 1))
    raw = msgpack.unpackb(pl.finish(pl.encode_bvh(f, 0), 1))["values"]
    assert isinstance(raw, bytes) and len(raw) == 4 * SKEL.n_channels
    assert np.array_equal(np.frombuffer(raw, "<f4"), f.values.astype(np.float32))
    assert d["values"].shape == (SKEL.n_channels,) and d["values"].dtype == np.float32
    assert d["v"] == 1 and d["actor"] == "alice"


def test_calc_fields_shapes_and_values() -> None:
    f = _frame(3)
    d = pl.decode(pl.finish(pl.encode_calc(f, 9), 2))
    assert d["bones"] == 21
    for key, width in (("X", 3), ("V", 3), ("Q", 4), ("A", 3), ("W", 3)):
        assert d[key].shape == (21, width)
        np.testing.assert_array_equal(d[key], getattr(f.calc, key)[0].astype(np.float32))
    assert d["contact"] == [0.25, 1.0]


def test_skeleton_fields_follow_the_contract() -> None:
    body = pl.encode_skeleton("alice", SKEL, CALC_BONES_21, 0, 42, 0.35, STAMP, frame_time=1 / 120)
    d = pl.decode(pl.finish(body, STAMP + 1))
    assert d["joints"] == list(SKEL.joints)
    assert d["parents"][0] == -1 and d["parents"] == list(SKEL.parents)
    np.testing.assert_array_equal(d["offsets"], SKEL.offsets)
    assert d["channels"][0] == ["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"]
    assert d["end_sites"]["Head"] == [0.0, 16.45, 0.0]
    assert d["frame_time"] == 1 / 120 and d["calc_bones"] == list(CALC_BONES_21) and d["rotation_order"] == "YXZ"
    raw = msgpack.unpackb(pl.finish(body, 1))
    assert isinstance(raw["offsets"], list) and raw["offsets"][0] == [0.0, 95.729, 0.0]


def test_decode_then_reencode_is_byte_identical() -> None:
    sk_body = pl.encode_skeleton("alice", SKEL, CALC_BONES_21, 3, 42, 0.35, STAMP, frame_time=0.01)
    info = pl.skeleton_from_payload(pl.decode(pl.finish(sk_body, 1)))
    assert info.skeleton == SKEL and info.frame_time == 0.01 and info.calc_bones == CALC_BONES_21
    assert pl.encode_skeleton("alice", info.skeleton, info.calc_bones, 3, 42, 0.35, STAMP, frame_time=info.frame_time) == sk_body
    f = _frame(5)
    bvh_body, calc_body = pl.encode_bvh(f, 11), pl.encode_calc(f, 11)
    g = pl.frame_from_payloads(info, pl.decode(pl.finish(bvh_body, 1)), pl.decode(pl.finish(calc_body, 2)))
    assert (g.actor, g.frame, g.t, g.stamp_ns) == (f.actor, f.frame, f.t, f.stamp_ns)
    assert pl.encode_bvh(g, 11) == bvh_body
    assert pl.encode_calc(g, 11) == calc_body


def test_status_payload() -> None:
    body = pl.encode_status(4, STAMP, {"alice": 119.5}, {"zmq": 2}, {"replay": "streaming"}, extra={"subscribers": {"zmq": 3}})
    d = pl.decode(pl.finish(body, STAMP))
    assert d["fps"] == {"alice": 119.5} and d["dropped"] == {"zmq": 2} and d["sources"] == {"replay": "streaming"}
    assert d["subscribers"] == {"zmq": 3} and d["seq"] == 4 and d["actor"] == ""
    assert list(d)[-1] == "pub_ns"
    with pytest.raises(ValueError, match="clash"):
        pl.encode_status(0, STAMP, {}, {}, {}, extra={"seq": 1})


def test_many_fields_use_map16_header() -> None:
    extra = {f"k{i:02d}": i for i in range(20)}
    d = pl.decode(pl.finish(pl.encode_status(0, STAMP, {}, {}, {}, extra=extra), 9))
    assert d["k19"] == 19 and d["pub_ns"] == 9


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"\xc1garbage", "not valid msgpack"),
        (msgpack.packb([1, 2, 3]), "expected a map"),
        (msgpack.packb({"v": 2}), "version"),
        (msgpack.packb({"v": 1, "values": b"\x00\x00\x00"}), "float32"),
        (msgpack.packb({"v": 1, "bones": 2, "X": b"\x00" * 12}), "rows"),
        (msgpack.packb({"v": 1, "X": [1.0, 2.0, 3.0]}), "bin"),
    ],
)
def test_bad_payloads_raise_protocol_error(payload: bytes, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        pl.decode(payload)


def test_body_of_rejects_unfinished_payload() -> None:
    with pytest.raises(ProtocolError, match="pub_ns"):
        pl.body_of(pl.encode_bvh(_frame(), 0))


def test_skeleton_payload_missing_field() -> None:
    d = pl.decode(pl.finish(pl.encode_skeleton("a", SKEL, (), 0, 0, 0.0, 1), 0))
    del d["joints"]
    with pytest.raises(ProtocolError, match="joints"):
        pl.skeleton_from_payload(d)


def test_bvh_payload_wrong_channel_count() -> None:
    info = pl.SkeletonInfo(SKEL, CALC_BONES_21, 0.01)
    d = pl.decode(pl.finish(pl.encode_bvh(_frame(), 0), 0))
    d["values"] = d["values"][:-1]
    with pytest.raises(ProtocolError, match="channels"):
        pl.frame_from_payloads(info, d)


@settings(max_examples=50, deadline=None)
@given(
    values=st.lists(st.floats(width=32, allow_nan=False), min_size=1, max_size=400),
    seq=st.integers(0, 2**63 - 1),
    frame=st.integers(-(2**31), 2**32),
    t=st.floats(allow_nan=False, allow_infinity=False),
    pub=st.integers(0, 2**64 - 1),
    actor=st.text(max_size=40),
)
def test_bvh_round_trip_property(values: list[float], seq: int, frame: int, t: float, pub: int, actor: str) -> None:
    f = Frame(actor, SKEL, frame, t, STAMP, np.asarray(values, dtype=np.float64))
    payload = pl.finish(pl.encode_bvh(f, seq), pub)
    d = pl.decode(payload)
    assert d["pub_ns"] == pub and d["seq"] == seq and d["frame"] == frame and d["t"] == t and d["actor"] == actor
    np.testing.assert_array_equal(d["values"], np.asarray(values, dtype=np.float32))
    assert pl.body_of(payload) == pl.encode_bvh(f, seq)


def test_bodies_equal_a_plain_msgpack_map_of_the_same_entries() -> None:
    """An independent oracle: msgpack.packb of the whole map (pub_ns last) gives the finished payload."""
    sk = axis_neuron_skeleton()
    rng = np.random.default_rng(5)
    calc = CalcData(
        CALC_BONES_21,
        rng.normal(size=(2, 21, 3)),
        rng.normal(size=(2, 21, 3)),
        rng.normal(size=(2, 21, 4)),
        rng.normal(size=(2, 21, 3)),
        rng.normal(size=(2, 21, 3)),
        rng.random((2, 2)),
    )
    values = rng.normal(size=sk.n_channels)
    for actor, seq, stamp in (("a", 0, 1), ("actor-with-a-much-longer-name-than-31-bytes", 70000, 2**62), ("\u00fc", 2**33, 5)):
        frame = Frame(actor, sk, 7, 0.25, stamp, values, calc.frame(1))
        common = {"v": 1, "actor": actor, "seq": seq, "frame": 7, "t": 0.25, "stamp_ns": stamp}
        want_bvh = {**common, "epoch": 0, "values": values.astype("<f4").tobytes(), "pub_ns": 2**40}
        assert pl.finish(pl.encode_bvh(frame, seq), 2**40) == msgpack.packb(want_bvh, use_bin_type=True)
        want_calc = {
            **common,
            "epoch": 0,
            "bones": 21,
            **{k: getattr(calc, k)[1].astype("<f4").tobytes() for k in ("X", "V", "Q", "A", "W")},
            "contact": [float(c) for c in calc.contact[1]],
            "pub_ns": 2**63,
        }
        assert pl.finish(pl.encode_calc(frame, seq), 2**63) == msgpack.packb(want_calc, use_bin_type=True)
    extra = {f"k{i:02d}": i for i in range(20)}  # more than 15 list items and map entries
    want = {
        "v": 1,
        "actor": "",
        "seq": 3,
        "frame": 3,
        "t": 1.5,
        "stamp_ns": 1_500_000_000,
        "fps": {"a": 1.0},
        "dropped": {},
        "sources": {},
        **extra,
        "pub_ns": 2**41,
    }
    assert pl.finish(pl.encode_status(3, 1_500_000_000, {"a": 1.0}, {}, {}, extra), 2**41) == msgpack.packb(want, use_bin_type=True)


def test_encode_frames_equals_encoding_each_frame() -> None:
    sk = axis_neuron_skeleton()
    rng = np.random.default_rng(9)

    def calc(n_bones: int, frames: int = 1) -> CalcData:
        bones = CALC_BONES_21 if n_bones == 21 else tuple(sk.joints)
        return CalcData(bones, *(rng.normal(size=(frames, len(bones), w)) for w in (3, 3, 4, 3, 3)), rng.random((frames, 2)))

    same = [Frame(f"a{k}", sk, k, 0.1 * k, 1000 + k, rng.normal(size=sk.n_channels), calc(21)) for k in range(5)]
    mixed = (
        same[:2]
        + [Frame("b", sk, 9, 0.9, 5, rng.normal(size=sk.n_channels), calc(59))]
        + [Frame("c", sk, 1, 0.0, 6, rng.normal(size=sk.n_channels), calc(21, 3))]
    )
    for frames in (same, mixed, same[:1]):
        seqs = [(7 * k, 300 + k) for k in range(len(frames))]
        want = [(pl.encode_bvh(f, sb), pl.encode_calc(f, sc)) for f, (sb, sc) in zip(frames, seqs)]
        assert pl.encode_frames(frames, seqs) == want
    with pytest.raises(ValueError, match="no BVH values"):
        pl.encode_frames([same[0], Frame("x", sk, 0, 0.0, 0, None, calc(21))], [(0, 0), (0, 0)])


def _plain_bodies(frame: Frame, seq_bvh: int, seq_calc: int) -> tuple[bytes, bytes]:
    """The bvh and calc bodies as msgpack.packb of the contract's maps (the oracle), pub_ns stripped."""
    calc = frame.calc
    assert calc is not None and frame.values is not None
    common = {"v": 1, "actor": frame.actor, "frame": frame.frame, "t": frame.t, "stamp_ns": frame.stamp_ns}

    def pack(seq: int, fields: dict[str, object]) -> bytes:
        d = {"v": 1, "actor": frame.actor, "seq": seq, **common, "epoch": frame.epoch, **fields, "pub_ns": 2**63}
        return pl.body_of(msgpack.packb(d, use_bin_type=True))

    with np.errstate(over="ignore"):  # values beyond float32 become infinities, as in the encoder
        bvh = pack(seq_bvh, {"values": np.asarray(frame.values).astype("<f4").tobytes()})
        arrays = {k: getattr(calc, k)[-1].astype("<f4").tobytes() for k in ("X", "V", "Q", "A", "W")}
    return bvh, pack(seq_calc, {"bones": len(calc.bones), **arrays, "contact": calc.contact[-1].tolist()})


def test_batch_bodies_equal_a_plain_msgpack_map_on_the_demo_and_random_frames() -> None:
    """encode_frames (one buffer for a batch's arrays), encode_bvh and encode_calc give the oracle's bytes."""
    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh

    take = read_bvh(demo_path())
    calc = take.to_calc()
    n = take.n_frames
    batches = [
        [
            Frame(
                f"actor{k}",
                take.skeleton,
                i,
                i * take.frame_time,
                STAMP + i,
                take.motion[(i + 37 * k) % n],
                calc.frame((i + 37 * k) % n),
                epoch=k,
            )
            for k in range(8)
        ]
        for i in range(0, n, 97)
    ]
    rng = np.random.default_rng(11)
    specials = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 3.4e38, 3.5e38, 1e-46, 5e-324, 2.0**24 + 1.0])

    def arr(*shape: int) -> np.ndarray:
        a = rng.normal(size=shape) * 10.0 ** rng.integers(-3, 6)
        hit = rng.random(shape) < 0.05
        a[hit] = rng.choice(specials, size=int(hit.sum()))
        return a

    for _ in range(60):
        bones = int(rng.choice([1, 3, 21, 59]))
        batch = []
        for k in range(int(rng.integers(1, 9))):
            c = CalcData(
                tuple(f"b{j}" for j in range(bones)),
                arr(1, bones, 3),
                arr(1, bones, 3),
                arr(1, bones, 4),
                arr(1, bones, 3),
                arr(1, bones, 3),
                arr(1, 2),
            )
            actor = str(rng.choice(["a", "", "a-name-longer-than-31-bytes-" * 3, "\u00fc\u00df"])) + str(k)
            frame_no, t = int(rng.integers(-(2**40), 2**40)), float(arr(1)[0])
            batch.append(
                Frame(actor, SKEL, frame_no, t, int(rng.integers(0, 2**63)), arr(SKEL.n_channels), c, epoch=int(rng.integers(0, 2**32)))
            )
        batches.append(batch)
    for batch in batches:
        seqs = [(s, s) if k % 2 else (s, int(rng.integers(0, 2**63))) for k, s in enumerate(rng.integers(0, 2**40, len(batch)).tolist())]
        want = [_plain_bodies(f, sb, sc) for f, (sb, sc) in zip(batch, seqs)]
        with np.errstate(over="ignore"):
            assert pl.encode_frames(batch, seqs) == want
            assert [(pl.encode_bvh(f, sb), pl.encode_calc(f, sc)) for f, (sb, sc) in zip(batch, seqs)] == want

"""Hostile inputs the decoder tests and the hub tests share."""

from __future__ import annotations

import msgpack
import numpy as np

from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.protocols import payload as pl
from axisbridge.protocols.cobs import cobs_encode
from axisbridge.protocols.crc import crc32c
from axisbridge.protocols.sensor_packet import HEADER, MAGIC

SKEL = axis_neuron_skeleton(name="alice")


def empty_record_datagram() -> bytes:
    """27 bytes: a header announcing 1 record, no record bytes, a valid CRC-32C, COBS framed."""
    header = HEADER.pack(MAGIC, 1, 0, 7, 1, 0, 5, 1000)
    raw = header + crc32c(header).to_bytes(4, "little")
    return b"\x00" + cobs_encode(raw) + b"\x00"


def calc_frame_payloads(frame: int = 3) -> dict[str, bytes]:
    """Finished skeleton, bvh and calc payloads of one frame of actor alice (21-bone calc)."""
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


def with_field(payload: bytes, key: str, value: object) -> bytes:
    d = msgpack.unpackb(payload, raw=False)
    d[key] = value
    return msgpack.packb(d, use_bin_type=True)

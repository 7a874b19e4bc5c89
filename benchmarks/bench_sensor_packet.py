"""Throughput of the raw sensor path: CRC-32C, COBS, sensor packet encode/decode, vendor hub frames.

Run: ``python benchmarks/bench_sensor_packet.py [--json benchmarks/results/bench_sensor_packet.json]``.
A hub at 120 Hz needs 120 packets/s; the numbers say how much CPU that costs.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import best_of  # benchmarks/_timing.py

from axisbridge.protocols.cobs import cobs_decode, cobs_encode
from axisbridge.protocols.crc import crc32c, crc32c_bytewise
from axisbridge.protocols.sensor_packet import MODULE_SEGMENTS, PacketDecoder, SensorPacket, SensorRecord, encode_packet, encode_payload
from axisbridge.protocols.suit_frame import SuitFrameDecoder, encode_suit_frame


def make_packet(seq: int, full: bool) -> SensorPacket:
    rng = np.random.default_rng(seq)
    recs = [
        SensorRecord(
            m, rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 40 if full else None, rng.normal(size=4) if full else None
        )
        for m in MODULE_SEGMENTS
    ]
    return SensorPacket(1, 1, seq, seq * 8333, recs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    add_json_option(ap)
    args = ap.parse_args()

    rows: list[tuple[str, str]] = []
    numbers: list[dict[str, object]] = []  # the same rows for --json, each number's unit in its key
    payload = os.urandom(942)
    t = best_of(lambda: crc32c(payload), 2000)
    rows.append(("CRC-32C positional table (numpy), 942 B", f"{t * 1e6:.1f} us ({len(payload) / t / 1e6:.1f} MB/s)"))
    numbers.append({"operation": rows[-1][0], "us": t * 1e6, "mb_per_s": len(payload) / t / 1e6})
    t = best_of(lambda: crc32c_bytewise(payload), 2000)
    rows.append(("CRC-32C byte-wise table (reference), 942 B", f"{t * 1e6:.1f} us"))
    numbers.append({"operation": rows[-1][0], "us": t * 1e6})

    full = make_packet(1, True)
    raw = encode_payload(full)
    enc = cobs_encode(raw)
    t = best_of(lambda: cobs_encode(raw), 5000)
    rows.append(("COBS encode, 942 B packet payload", f"{t * 1e6:.1f} us"))
    numbers.append({"operation": rows[-1][0], "us": t * 1e6})
    t = best_of(lambda: cobs_decode(enc), 5000)
    rows.append(("COBS decode, same", f"{t * 1e6:.1f} us"))
    numbers.append({"operation": rows[-1][0], "us": t * 1e6})

    for label, is_full in (("17 modules, all fields (946 B)", True), ("17 modules, IMU only", False)):
        p = make_packet(1, is_full)
        t = best_of(lambda p=p: encode_packet(p), 2000)
        rows.append((f"encode_packet, {label}", f"{t * 1e6:.1f} us ({1 / t:,.0f} packets/s)"))
        numbers.append({"operation": rows[-1][0], "us": t * 1e6, "packets_per_s": 1 / t})
        stream = b"".join(encode_packet(make_packet(i, is_full)) for i in range(1000))
        chunks = [stream[i : i + 4096] for i in range(0, len(stream), 4096)]

        def decode_stream(chunks: list[bytes] = chunks) -> None:
            dec = PacketDecoder()
            for c in chunks:
                dec.feed(c)

        t = best_of(decode_stream, 1, repeat=5) / 1000
        rows.append(
            (
                f"PacketDecoder.feed, {label}, 4 kB chunks",
                f"{t * 1e6:.1f} us/packet ({1 / t:,.0f} packets/s; 120 Hz = {120 * t * 100:.2f} % of a core)",
            )
        )
        numbers.append(
            {"operation": rows[-1][0], "us_per_packet": t * 1e6, "packets_per_s": 1 / t, "pct_of_a_core_at_120_hz": 120 * t * 100}
        )

    hub = b"".join(encode_suit_frame(0x09, k & 0xFF, 0x01, 0xC0, bytes(31)) for k in range(2000))
    t = best_of(lambda: SuitFrameDecoder().feed(hub, final=True), 1, repeat=5) / 2000
    rows.append(("SuitFrameDecoder, 0x09 IMU frames", f"{t * 1e6:.1f} us/frame ({1 / t:,.0f} frames/s)"))
    numbers.append({"operation": rows[-1][0], "us_per_frame": t * 1e6, "frames_per_s": 1 / t})

    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    if args.json is not None:
        write_results(args.json, {"operations": numbers}, TIMING_NOTE + " Best of 5 runs per operation.")


if __name__ == "__main__":
    main()

"""Throughput of the Axis Neuron path: packet encode/decode, stream reassembly, simulator -> source over loopback.

Run: ``python benchmarks/bench_axis.py [--json benchmarks/results/bench_axis.json]``.
Axis Neuron sends 60-120 frames/s per avatar; the numbers say how much CPU
that costs and how many avatars one core could take.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import platform
import time
from datetime import date

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import best_of  # benchmarks/_timing.py

from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.protocols import axis_neuron as an
from axisbridge.take import Take
from axisbridge_plugins.sources.axis import AxisTcpSource
from axisbridge_simulator import AxisNeuronSimulator


def _us(t: float) -> str:
    return f"{t * 1e6:.1f} us"


async def _loopback(fmt: str, frames: int) -> float:
    """Frames/s from a simulator sending as fast as it can to an axis+tcp source."""
    sk = axis_neuron_skeleton()
    motion = np.random.default_rng(0).uniform(-60, 60, (200, sk.n_channels))
    take = Take(sk, motion, 1 / 120, "bench")
    sim = AxisNeuronSimulator(take, bvh_port=0, calc_port=None, fmt=fmt, max_client_buffer=1 << 26)
    await sim.start()
    src = AxisTcpSource.from_uri(f"axis+tcp://127.0.0.1:{sim.ports['bvh']}?format={fmt}")
    got = 0

    async def read() -> None:
        nonlocal got
        async with contextlib.aclosing(src.frames()) as it:
            async for _ in it:
                got += 1
                if got >= frames:
                    return

    reader = asyncio.create_task(read())
    await sim.wait_clients(1)
    t = time.perf_counter()
    i = 0
    while not reader.done():
        for _ in range(50):
            sim.send_frame(i)
            i += 1
        await asyncio.sleep(0)
    elapsed = time.perf_counter() - t
    await src.close()
    await sim.stop()
    return frames / elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    add_json_option(ap)
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    rows: list[tuple[str, str]] = []
    numbers: list[dict[str, object]] = []  # the same rows for --json, each number's unit in its key

    def timed(name: str, seconds: float) -> None:
        rows.append((name, _us(seconds)))
        numbers.append({"operation": name, "us": seconds * 1e6})

    bvh = rng.uniform(-180, 180, 180).astype(np.float32)
    disp = rng.uniform(-180, 180, 354).astype(np.float32)
    calc = rng.normal(size=946).astype(np.float32)
    pk_bvh = an.encode_bvh_binary(bvh, 0, "Avatar00", 1)
    pk_calc = an.encode_calc_binary(calc, 0, "Avatar00", 1)
    timed("encode BVH binary, 180 values", best_of(lambda: an.encode_bvh_binary(bvh, 0, "Avatar00", 1), 20000))
    timed("encode calc binary, 946 values", best_of(lambda: an.encode_calc_binary(calc, 0, "Avatar00", 1), 20000))
    timed("decode BVH binary (one packet)", best_of(lambda: an.decode_binary(pk_bvh), 20000))
    timed("encode BVH string, 354 values", best_of(lambda: an.encode_string(disp, 0, "Avatar00"), 2000))
    s_calc = an.encode_string(calc, 0, "Avatar00")
    timed("encode calc string, 946 values", best_of(lambda: an.encode_string(calc, 0, "Avatar00"), 1000))

    n = 2000
    stream = b"".join(an.encode_bvh_binary(bvh, i % 4, f"A{i % 4}", i) for i in range(n))
    chunks = [stream[j : j + 65536] for j in range(0, len(stream), 65536)]

    def feed_all() -> None:
        dec = an.StreamDecoder()
        for c in chunks:
            dec.feed(c)

    t = best_of(feed_all, 1, 5)
    rows.append((f"StreamDecoder, {n} BVH packets in 64 KiB reads", f"{t / n * 1e6:.1f} us/packet ({len(stream) / t / 1e6:.0f} MB/s)"))
    numbers.append({"operation": rows[-1][0], "us_per_packet": t / n * 1e6, "mb_per_s": len(stream) / t / 1e6})
    one = [pk_bvh[j : j + 1] for j in range(len(pk_bvh))]

    def feed_bytes() -> None:
        dec = an.StreamDecoder()
        for c in one:
            dec.feed(c)

    timed("StreamDecoder, one packet fed 1 byte at a time", best_of(feed_bytes, 20))
    calc_stream = b"".join(an.encode_calc_binary(calc, 0, "A", i) for i in range(500))
    t = best_of(lambda: an.StreamDecoder().feed(calc_stream), 1, 5)
    rows.append(("StreamDecoder, 500 calc packets in one read", f"{t / 500 * 1e6:.1f} us/packet"))
    numbers.append({"operation": rows[-1][0], "us_per_packet": t / 500 * 1e6})
    text = b"".join(an.encode_string(disp, i % 4, f"A{i % 4}") for i in range(500))
    t = best_of(lambda: an.StringStreamDecoder("bvh").feed(text), 1, 5)
    rows.append(("StringStreamDecoder, 500 BVH frames (354 values)", f"{t / 500 * 1e6:.1f} us/frame"))
    numbers.append({"operation": rows[-1][0], "us_per_frame": t / 500 * 1e6})
    t = best_of(lambda: an.StringStreamDecoder("calc").feed(s_calc * 100), 1, 5)
    rows.append(("StringStreamDecoder, 100 calc frames (946 values)", f"{t / 100 * 1e6:.1f} us/frame"))
    numbers.append({"operation": rows[-1][0], "us_per_frame": t / 100 * 1e6})
    _ = pk_calc

    for fmt in ("binary", "string"):
        fps = asyncio.run(_loopback(fmt, 5000))
        rows.append((f"simulator -> axis+tcp source on loopback, {fmt} BVH, 1 process", f"{fps:,.0f} frames/s"))
        numbers.append({"operation": rows[-1][0], "frames_per_s": fps})

    lines = [
        "## Axis Neuron wire format",
        "",
        f"`python benchmarks/bench_axis.py` on {platform.machine()} / Python {platform.python_version()}, {date.today().isoformat()}. "
        "Best of 5 runs. Axis Neuron sends 60-120 frames/s per avatar.",
        "",
        "| operation | time |",
        "|---|---:|",
    ]
    lines += [f"| {name} | {value} |" for name, value in rows]
    lines.append("")
    lines.append("(The loopback rows include the simulator's encoding and the source's Frame building in the same event loop.)")
    text_out = "\n".join(lines) + "\n"
    print(text_out)
    if args.json is not None:
        write_results(args.json, {"operations": numbers}, TIMING_NOTE + " Best of 5 runs per operation.")


if __name__ == "__main__":
    main()

"""Live latency: source frame received -> a subscriber holds the decoded frame.

The hub replays the bundled demo take (59 joints) for each of A actors at
its 120 Hz on absolute deadlines (``ReplaySource``, one per actor), runs the
pipeline (causal calc), encodes once and publishes on a real ZeroMQ PUB
socket. One child process connects S SUB sockets and, for every ``calc/``
message (the last message of a frame), records ``time.time_ns()`` after
:func:`axisbridge.protocols.payload.decode` minus the payload's ``stamp_ns``
(set when the source produced the frame). Same machine, same clock.

Hub CPU is the hub process's user + system time over the measured window
divided by the frames it published (and as % of one core).

    python benchmarks/bench_latency.py                                              # print a markdown section
    python benchmarks/bench_latency.py --json benchmarks/results/bench_latency.json  # also write the results as JSON
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import platform
import resource
import time
from pathlib import Path

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import free_port


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _restamped(source: object) -> object:
    """A recording replays its recorded ``stamp_ns``; re-stamp on emission, as a live source would."""
    from axisbridge.plugin import Source

    class Restamped(Source):
        def __init__(self) -> None:
            super().__init__()
            self.name = source.name  # type: ignore[attr-defined]

        async def frames(self):  # type: ignore[no-untyped-def]
            async for f in source.frames():  # type: ignore[attr-defined]
                f.stamp_ns = time.time_ns()
                yield f

        def stats(self):  # type: ignore[no-untyped-def]
            return source.stats()  # type: ignore[attr-defined]

    return Restamped()


def subscriber(port: int, n_sockets: int, warmup: float, duration: float, ready: mp.synchronize.Event, out: mp.Queue) -> None:
    """Child process: S SUB sockets, decode every message, latency of each calc/ message (ns)."""
    import zmq

    from axisbridge.protocols.payload import decode

    ctx = zmq.Context()
    poller = zmq.Poller()
    socks = []
    for _ in range(n_sockets):
        s = ctx.socket(zmq.SUB)
        s.setsockopt(zmq.SUBSCRIBE, b"")
        s.connect(f"tcp://127.0.0.1:{port}")
        poller.register(s, zmq.POLLIN)
        socks.append(s)
    ready.set()
    lat: list[int] = []
    hub: list[int] = []
    start = None
    while True:
        events = poller.poll(200)
        now = time.monotonic()
        if start is None and events:
            start = now
        if start is not None and now - start > warmup + duration:
            break
        for s, _ in events:
            while True:
                try:
                    topic, payload = s.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                d = decode(payload)
                if topic.startswith(b"calc/") and start is not None and now - start > warmup:
                    lat.append(time.time_ns() - d["stamp_ns"])
                    hub.append(d["pub_ns"] - d["stamp_ns"])
    for s in socks:
        s.close(0)
    ctx.term()
    out.put((np.asarray(lat, dtype=np.int64), np.asarray(hub, dtype=np.int64)))


async def run_case(n_actors: int, n_subs: int, warmup: float, duration: float, mcaps: list[Path] | None = None) -> dict[str, float]:
    """One case; ``mcaps`` (one recording per actor) replays frames that already carry calc."""
    from axisbridge.data import demo_path
    from axisbridge.hub.hub import Hub
    from axisbridge_plugins.sinks.zmq import ZmqSink
    from axisbridge_plugins.sources.replay import ReplaySource

    port = free_port()
    mpctx = mp.get_context("spawn")
    ready, out = mpctx.Event(), mpctx.Queue()
    child = mpctx.Process(target=subscriber, args=(port, n_subs, warmup, duration, ready, out))
    child.start()
    await asyncio.to_thread(ready.wait, 30)
    if mcaps is None:
        sources = [ReplaySource(str(demo_path()), loop=True, actor=f"actor{i}") for i in range(n_actors)]
    else:
        sources = [_restamped(ReplaySource(str(mcaps[i]), loop=True)) for i in range(n_actors)]
    sink = ZmqSink(port=port, hwm=10000)
    hub = Hub(sources, [sink], freeze_gc=True)  # as axisbridge serve runs it
    run = asyncio.create_task(hub.run(warmup + duration + 30))
    await asyncio.sleep(warmup + 0.5)
    cpu0, wall0, sent0 = _cpu(), time.monotonic(), sink.sent
    await asyncio.sleep(duration)
    cpu1, wall1, sent1 = _cpu(), time.monotonic(), sink.sent
    lat, hub_lat = await asyncio.to_thread(out.get, True, 60)
    hub.stop()
    await run
    child.join(10)
    st = hub.status()
    n_frames = (sent1 - sent0) / 2  # bvh + calc per frame (plus one skeleton a second per actor)
    fps = n_frames / (wall1 - wall0)
    ms = lat / 1e6
    return {
        "source": "bvh" if mcaps is None else "mcap",
        "actors": n_actors,
        "subs": n_subs,
        "samples": int(lat.size),
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "p999": float(np.percentile(ms, 99.9)),
        "max": float(ms.max()),
        "hub_p50": float(np.percentile(hub_lat / 1e6, 50)),
        "hub_p99": float(np.percentile(hub_lat / 1e6, 99)),
        "cpu_pct": 100 * (cpu1 - cpu0) / (wall1 - wall0),
        "cpu_us_per_frame": 1e6 * (cpu1 - cpu0) / max(1.0, n_frames),
        "fps": fps,
        "dropped": sum(st["dropped"].values()),
    }


def run_floor(n_actors: int, n_subs: int, warmup: float, duration: float) -> dict[str, float]:
    """The same subscriber and payloads from a plain pyzmq PUB loop (no hub, no asyncio): the floor of this machine.

    Per 120 Hz tick (absolute deadlines) and actor: the demo take's next frame
    with its calc, stamped, encoded (bvh and calc bodies) and sent, as a
    minimal hand-written publisher would.
    """
    import zmq

    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh
    from axisbridge.model.frame import Frame
    from axisbridge.protocols.payload import encode_bvh, encode_calc, finish

    take = read_bvh(demo_path())
    calc = take.to_calc()
    port = free_port()
    mpctx = mp.get_context("spawn")
    ready, out = mpctx.Event(), mpctx.Queue()
    child = mpctx.Process(target=subscriber, args=(port, n_subs, warmup, duration, ready, out))
    child.start()
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 10000)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(f"tcp://127.0.0.1:{port}")
    ready.wait(30)
    time.sleep(0.5)  # subscriptions arrive
    topics = [(f"bvh/actor{a}".encode(), f"calc/actor{a}".encode()) for a in range(n_actors)]
    t0, i, end = time.monotonic(), 0, time.monotonic() + warmup + duration + 1.0
    while time.monotonic() < end:
        delay = t0 + i * take.frame_time - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        k = i % take.n_frames
        stamp = time.time_ns()  # one stamp a tick, as the hub's sources stamp every actor's frame on emission
        for a, (t_bvh, t_calc) in enumerate(topics):
            frame = Frame(f"actor{a}", take.skeleton, k, i * take.frame_time, stamp, take.motion[k], calc.frame(k))
            pub.send_multipart([t_bvh, finish(encode_bvh(frame, i), time.time_ns())])
            pub.send_multipart([t_calc, finish(encode_calc(frame, i), time.time_ns())])
        i += 1
    lat, _hub = out.get(True, 60)
    child.join(10)
    pub.close(0)
    ctx.term()
    ms = lat / 1e6
    return {
        "source": "plain pyzmq, no hub",
        "actors": n_actors,
        "subs": n_subs,
        "samples": int(lat.size),
        "p50": float(np.percentile(ms, 50)),
        "p99": float(np.percentile(ms, 99)),
        "p999": float(np.percentile(ms, 99.9)),
        "max": float(ms.max()),
        "fps": n_actors / take.frame_time,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=8.0, help="measured seconds per case")
    ap.add_argument("--warmup", type=float, default=1.0)
    add_json_option(ap)
    args = ap.parse_args()
    import tempfile

    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh
    from axisbridge.formats.mcap import save_mcap

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        take = read_bvh(demo_path())
        mcaps = [Path(tmp) / f"actor{i}.mcap" for i in range(8)]
        for i, path in enumerate(mcaps):
            save_mcap(take, path, actor=f"actor{i}")
        for source in ("floor", "mcap", "bvh"):
            for actors, subs in ((1, 1), (1, 8), (8, 1), (8, 8)):
                if source == "floor":
                    r = run_floor(actors, subs, args.warmup, args.duration)
                else:
                    r = asyncio.run(run_case(actors, subs, args.warmup, args.duration, mcaps if source == "mcap" else None))
                print(r, flush=True)
                rows.append(r)
    lines = [
        "",
        "## Live latency",
        "",
        f"`python benchmarks/bench_latency.py` on {platform.machine()} / Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}, "
        f"{args.duration:g} s per case after {args.warmup:g} s warm-up. Source frame produced (`stamp_ns`) -> decoded `calc/` payload "
        "in a subscriber process (every message decoded); hub = replay of the 59-joint demo take per actor at 120 Hz + causal calc + "
        'encode once + ZeroMQ PUB on loopback, run as `axisbridge serve` runs it (`freeze_gc`). "In hub" = `pub_ns - stamp_ns` '
        "of the same messages (without transport and subscriber). Hub CPU = the hub process's user+system time.",
        "",
        "Source `mcap`: each actor replays a recording of the demo take whose frames already carry calc, so the hub's own path is "
        "measured (encode once + fan out + send). Source `bvh`: each actor replays the .bvh and the pipeline computes calc "
        "causally per frame (`LiveCalc`). Source `plain pyzmq, no hub`: the same payloads encoded and sent by a bare pyzmq PUB loop "
        "(no asyncio, no pipeline) to the same subscriber process: what this machine's sockets, threads and scheduler cost on "
        "their own; in brackets each hub row's p99 as a multiple of it.",
        "",
        "| source | actors | subscribers | frames/s | p50 ms | p99 ms | p99.9 ms | max ms | in hub p50 ms | in hub p99 ms | hub CPU % of a core | hub CPU us/frame | dropped |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    floor = {(r["actors"], r["subs"]): r for r in rows if "hub_p50" not in r}
    for r in rows:
        if "hub_p50" not in r:
            lines.append(
                f"| {r['source']} | {r['actors']} | {r['subs']} | {r['fps']:.0f} | {r['p50']:.2f} | {r['p99']:.2f} | "
                f"{r['p999']:.2f} | {r['max']:.2f} | | | | | |"
            )
            continue
        base = floor.get((r["actors"], r["subs"]))
        ratio = f" ({r['p99'] / base['p99']:.1f}x)" if base else ""
        lines.append(
            f"| {r['source']} | {r['actors']} | {r['subs']} | {r['fps']:.0f} | {r['p50']:.2f} | {r['p99']:.2f}{ratio} | {r['p999']:.2f} | "
            f"{r['max']:.2f} | {r['hub_p50']:.2f} | {r['hub_p99']:.2f} | {r['cpu_pct']:.1f} | {r['cpu_us_per_frame']:.0f} | {r['dropped']} |"
        )
    lines.append("")
    lines.append(
        "2-core VM: the subscriber process (decoding up to 8 x 8 x 2 x 120 = 15 360 messages/s in Python) shares the cores with the hub, "
        "so the 8 x 8 tail mostly measures that process's queueing, not the hub's."
    )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.json is not None:
        write_results(
            args.json,
            {"duration_s": args.duration, "warmup_s": args.warmup, "cases": [_units(r, floor.get((r["actors"], r["subs"]))) for r in rows]},
            f"{TIMING_NOTE} Latency is stamp_ns (the source's frame) to the decoded calc/ payload in a "
            "subscriber process on the same machine and clock; in_hub is pub_ns - stamp_ns.",
        )


_UNITS = {
    "source": "source",
    "actors": "actors",
    "subs": "subscribers",
    "samples": "samples",
    "p50": "p50_ms",
    "p99": "p99_ms",
    "p999": "p99_9_ms",
    "max": "max_ms",
    "hub_p50": "in_hub_p50_ms",
    "hub_p99": "in_hub_p99_ms",
    "cpu_pct": "hub_cpu_pct_of_a_core",
    "cpu_us_per_frame": "hub_cpu_us_per_frame",
    "fps": "frames_per_s",
    "dropped": "frames_dropped",
}
"""The keys of a case's row in the JSON results, each number's unit in its name."""


def _units(row: dict[str, float], floor: dict[str, float] | None) -> dict[str, object]:
    """One case for the JSON results; a hub row also gets its p50 and p99 over the floor's of the same actors and subscribers."""
    out: dict[str, object] = {_UNITS[k]: v for k, v in row.items()}
    if "hub_p50" in row and floor is not None:
        out["p50_over_floor"] = row["p50"] / floor["p50"]
        out["p99_over_floor"] = row["p99"] / floor["p99"]
    return out


if __name__ == "__main__":
    main()

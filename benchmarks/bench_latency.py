"""Live latency and CPU of ``axisbridge serve`` against this machine's floor, measured in the same run.

Hub: the real ``axisbridge serve --profile`` process as users run it: the
bundled demo take (59 joints, 120 Hz) replayed per actor on absolute
deadlines, calc computed in the pipeline, published to ZeroMQ on loopback
and as VMC over OSC (UDP, to a port nobody reads). Floor: a bare pyzmq PUB
process (no asyncio, no pipeline) that, per 120 Hz tick on absolute deadlines
and actor, stamps ``time.time_ns()`` and sends the same bvh and calc payloads
at once. The same subscriber process (S SUB sockets, every message decoded)
measures, for every ``calc/`` message: ``stamp_ns`` -> received (recv
returned) -> decoded, and ``pub_ns`` (just before the send) -> received.

Where the hub's time goes: the hub's own stage profile (``--profile``: the
status messages' ``profile``, median over its 1 s windows) from the wake-up
after the frame's deadline to each sink's send returning, then the
subscriber's transport and decode, so that every microsecond from
``stamp_ns`` to the decoded payload is attributed to a stage.

CPU: user + system time of the publishing process (all its threads,
``/proc/PID/stat``, Linux) over the measured window, as % of one core.

    python benchmarks/bench_latency.py                                              # print a markdown section
    python benchmarks/bench_latency.py --json benchmarks/results/bench_latency.json  # also write the results as JSON
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import free_port

CASES = ((1, 1), (1, 8), (8, 1), (8, 8))
"""(actors, subscribers) of every case."""

TARGETS = {(1, 1): {"p50": 3.0, "p99": 2.0}, (8, 8): {"p99": 3.0}}
"""The issue's targets: the hub's percentile at most this multiple of the floor's, same actors and subscribers."""


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far, all threads (``/proc/PID/stat`` fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def subscriber(port: int, n_sockets: int, warmup: float, duration: float, ready: Any, out: Any) -> None:
    """Child process: S SUB sockets; per calc/ message stamp -> recv, pub -> recv, recv -> decoded (ns); status profiles."""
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
    rows: list[tuple[int, int, int]] = []
    profiles: list[dict[str, Any]] = []
    start = None
    while True:
        events = poller.poll(200)
        now = time.monotonic()
        if start is None and events:
            start = now
        if start is not None and now - start > warmup + duration:
            break
        measuring = start is not None and now - start > warmup
        for s, _ in events:
            while True:
                try:
                    topic, payload = s.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                received = time.time_ns()
                d = decode(payload)
                if not measuring:
                    continue
                if topic.startswith(b"calc/"):
                    rows.append((received - d["stamp_ns"], received - d["pub_ns"], time.time_ns() - received))
                elif topic == b"status" and s is socks[0] and "profile" in d:
                    profiles.append(d["profile"])
    for s in socks:
        s.close(0)
    ctx.term()
    out.put((np.asarray(rows, dtype=np.int64).reshape(-1, 3), profiles))


def floor_publisher(port: int, n_actors: int, seconds: float, ready: Any) -> None:
    """Child process: per 120 Hz tick (absolute deadlines) and actor, the demo's next bvh and calc payloads, stamped and sent."""
    import zmq

    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh
    from axisbridge.model.frame import Frame
    from axisbridge.protocols.payload import encode_bvh, encode_calc, finish

    take = read_bvh(demo_path())
    calc = take.to_calc()
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 10000)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(f"tcp://127.0.0.1:{port}")
    ready.set()
    topics = [(f"bvh/actor{a}".encode(), f"calc/actor{a}".encode()) for a in range(n_actors)]
    bodies = [[] for _ in range(take.n_frames)]  # bodies encoded ahead: the floor sends, it does not compute
    for k in range(take.n_frames):
        frame = Frame("actor", take.skeleton, k, k * take.frame_time, time.time_ns(), take.motion[k], calc.frame(k))
        bodies[k] = [encode_bvh(frame, k), encode_calc(frame, k)]
    t0, i = time.monotonic(), 0
    end = t0 + seconds
    while time.monotonic() < end:
        delay = t0 + i * take.frame_time - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        b_bvh, b_calc = bodies[i % take.n_frames]
        for t_bvh, t_calc in topics:
            stamp = time.time_ns()  # the frame is "received" now, just before its sends
            pub.send_multipart([t_bvh, finish(_restamp(b_bvh, stamp), time.time_ns())])
            pub.send_multipart([t_calc, finish(_restamp(b_calc, stamp), time.time_ns())])
        i += 1
    pub.close(0)
    ctx.term()


def _restamp(body: bytes, stamp_ns: int) -> bytes:
    """``body`` with its ``stamp_ns`` entry (msgpack uint64 after the key) set to ``stamp_ns``."""
    key = b"\xa8stamp_ns\xcf"
    at = body.index(key) + len(key)
    return body[:at] + stamp_ns.to_bytes(8, "big") + body[at + 8 :]


def serve_config(path: Path, port: int, osc_port: int, n_actors: int) -> Path:
    """A TOML config: n replays of the demo (actor0..), the default sinks (ZeroMQ, VMC over OSC), profiling on."""
    lines = ["[hub]", "profile = true", "status_line = false", ""]
    for a in range(n_actors):
        lines += ["[[sources]]", 'type = "replay"', 'path = "@demo"', "loop = true", f'actor = "actor{a}"', ""]
    lines += ["[[sinks]]", 'type = "zmq+tcp"', 'host = "127.0.0.1"', f"port = {port}", "hwm = 10000", ""]
    lines += ["[[sinks]]", 'type = "osc"', 'host = "127.0.0.1"', f"port = {osc_port}", ""]
    path.write_text("\n".join(lines))
    return path


def run_case(kind: str, n_actors: int, n_subs: int, warmup: float, duration: float, tmp: Path) -> dict[str, Any]:
    """One case: the subscriber process, then the publisher (the floor's child or ``axisbridge serve``), measured."""
    port = free_port()
    mpctx = mp.get_context("spawn")
    ready, out = mpctx.Event(), mpctx.Queue()
    sub = mpctx.Process(target=subscriber, args=(port, n_subs, warmup, duration, ready, out))
    sub.start()
    ready.wait(30)
    seconds = warmup + duration + 4.0
    if kind == "floor":
        pub_ready = mpctx.Event()
        proc: Any = mpctx.Process(target=floor_publisher, args=(port, n_actors, seconds, pub_ready))
        proc.start()
        pub_ready.wait(30)
        pid = proc.pid
    else:
        cfg = serve_config(tmp / f"serve{n_actors}.toml", port, free_port(), n_actors)
        proc = subprocess.Popen([sys.executable, "-m", "axisbridge", "serve", "-c", str(cfg)], stderr=subprocess.PIPE, text=True)
        pid = proc.pid
    time.sleep(1.0 + warmup)  # started, subscribers connected, warmed up
    cpu0, wall0 = proc_cpu_s(pid), time.monotonic()
    time.sleep(duration)
    cpu1, wall1 = proc_cpu_s(pid), time.monotonic()
    rows, profiles = out.get(True, 120)
    sub.join(10)
    if kind == "floor":
        proc.join(seconds + 10)
    else:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    ms = rows / 1e6
    total, transport, decode = ms[:, 0], ms[:, 1], ms[:, 2]
    return {
        "kind": kind,
        "actors": n_actors,
        "subs": n_subs,
        "samples": int(total.size),
        "p50": float(np.percentile(total, 50)),
        "p99": float(np.percentile(total, 99)),
        "p999": float(np.percentile(total, 99.9)),
        "max": float(total.max()),
        "transport_p50": float(np.percentile(transport, 50)),
        "transport_p99": float(np.percentile(transport, 99)),
        "decode_p50": float(np.percentile(decode, 50)),
        "cpu_pct": 100 * (cpu1 - cpu0) / (wall1 - wall0),
        "stages": _stages(profiles),
    }


def _stages(profiles: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Each hub stage's p50 and p99 (ms): the median over the status windows of the window's own percentile.

    Sinks are named by kind (``zmq``, ``osc``): their ports change from run to run.
    """
    names: dict[str, None] = {}
    for p in profiles:
        names.update(dict.fromkeys(p.get("stages_us", {})))
    out = {}
    for name in names:
        got = [p["stages_us"][name] for p in profiles if name in p.get("stages_us", {})]
        label = re.sub(r"(zmq|osc)\S*", r"\1", name)
        out[label] = {q: float(np.median([g[q] for g in got])) / 1e3 for q in ("p50", "p99")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=8.0, help="measured seconds per case")
    ap.add_argument(
        "--warmup", type=float, default=2.0, help="seconds after the first message before measuring (start-up: every actor reads its take)"
    )
    ap.add_argument("--cases", default=",".join(f"{a}x{s}" for a, s in CASES), help="ACTORSxSUBSCRIBERS, comma-separated")
    add_json_option(ap)
    args = ap.parse_args()
    cases = [tuple(int(x) for x in c.split("x")) for c in args.cases.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for actors, subs in cases:
            for kind in ("floor", "hub"):  # interleaved: each pair shares the machine's state of the moment
                r = run_case(kind, actors, subs, args.warmup, args.duration, Path(tmp))
                print({k: v for k, v in r.items() if k != "stages"}, flush=True)
                rows.append(r)
    text = report(rows, args)
    print(text)
    if args.json is not None:
        write_results(
            args.json,
            {"duration_s": args.duration, "warmup_s": args.warmup, "cases": rows, "ratios": ratios(rows)},
            f"{TIMING_NOTE} Latency is stamp_ns to the decoded calc/ payload in a subscriber process on the same machine "
            "and clock (ms); stages are the hub's --profile (ms, median over 1 s windows); cpu_pct is the publishing "
            "process's CPU as % of one core.",
        )


def ratios(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per case: the hub's p50, p99 and CPU over the floor's, with the target and PASS/FAIL where the issue sets one."""
    floor = {(r["actors"], r["subs"]): r for r in rows if r["kind"] == "floor"}
    out = []
    for r in rows:
        base = floor.get((r["actors"], r["subs"]))
        if r["kind"] != "hub" or base is None:
            continue
        entry: dict[str, Any] = {"actors": r["actors"], "subs": r["subs"]}
        for q in ("p50", "p99", "cpu_pct"):
            entry[f"{q}_over_floor"] = r[q] / base[q]
        for q, limit in TARGETS.get((r["actors"], r["subs"]), {}).items():
            entry[f"{q}_target"] = limit
            entry[f"{q}_pass"] = bool(r[q] / base[q] <= limit)
        out.append(entry)
    return out


def report(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """The markdown section: one row per case and publisher, the ratios, then the 1-actor hub's stage attribution."""
    lines = [
        "",
        "## Live latency against the floor",
        "",
        f"`python benchmarks/bench_latency.py` on {platform.machine()} / Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}, {args.duration:g} s per case after {args.warmup:g} s warm-up. stamp_ns -> decoded "
        "calc/ payload in a subscriber process (ms); hub = `axisbridge serve` (demo replay per actor, calc in the "
        "pipeline, ZeroMQ + VMC); floor = a bare pyzmq PUB of the same payloads.",
        "",
        "| publisher | actors | subscribers | p50 ms | p99 ms | p99.9 ms | pub -> recv p50 ms | CPU % of a core | p50 / floor | p99 / floor | CPU / floor |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    by_case = {(e["actors"], e["subs"]): e for e in ratios(rows)}
    for r in rows:
        e = by_case.get((r["actors"], r["subs"])) if r["kind"] == "hub" else None
        tail = "| | | |" if e is None else _ratio_cells(e)
        lines.append(
            f"| {r['kind']} | {r['actors']} | {r['subs']} | {r['p50']:.2f} | {r['p99']:.2f} | {r['p999']:.2f} | "
            f"{r['transport_p50']:.2f} | {r['cpu_pct']:.1f} {tail}"
        )
    hub1 = next((r for r in rows if r["kind"] == "hub" and r["actors"] == 1 and r["subs"] == 1), None)
    if hub1 is not None and hub1["stages"]:
        lines += ["", "Where the 1-actor hub's time goes (ms, p50 / p99 of each stage):", "", "| stage | p50 | p99 |", "|---|---:|---:|"]
        for name, s in hub1["stages"].items():
            lines.append(f"| {name} | {s['p50']:.3f} | {s['p99']:.3f} |")
        lines.append(f"| subscriber: pub_ns -> received | {hub1['transport_p50']:.3f} | {hub1['transport_p99']:.3f} |")
        lines.append(f"| subscriber: decode | {hub1['decode_p50']:.3f} | |")
        parts = [s["p50"] for name, s in hub1["stages"].items() if name in _CHAIN or name.startswith("zmq")]
        lines.append(
            f"| sum of the p50s from stamp_ns (to hub ... ZeroMQ send, transport, decode) | "
            f"{sum(parts) + hub1['transport_p50'] + hub1['decode_p50']:.3f} | |"
        )
        lines.append(f"| measured p50, stamp_ns -> decoded | {hub1['p50']:.3f} | |")
    return "\n".join(lines) + "\n"


_CHAIN = ("to hub", "queue", "pipeline", "encode")
"""The hub's stages between stamp_ns and the sinks (the wake-up comes before stamp_ns)."""


def _ratio_cells(e: dict[str, Any]) -> str:
    cells = []
    for q in ("p50", "p99", "cpu_pct"):
        cell = f"{e[f'{q}_over_floor']:.2f}x"
        if f"{q}_target" in e:
            cell += f" (<= {e[f'{q}_target']:g}x {'PASS' if e[f'{q}_pass'] else 'FAIL'})"
        cells.append(cell)
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    main()

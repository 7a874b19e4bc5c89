"""What python-osc's UDP servers receive of a real ``axisbridge serve`` sending VMC at 120 Hz.

For each server (``BlockingOSCUDPServer``, ``ThreadingOSCUDPServer``,
``AsyncIOOSCUDPServer``) the hub runs its embedded demo (59 joints, 120 Hz)
for ``--seconds`` with one ``osc`` sink (profile vmc) sending every datagram
to two targets on loopback: the server under test, and a reference receiver
in its own process (a bare socket with a 4 MB receive buffer that only counts)
which gives the number sent. The receiver counts datagrams, the
messages per address, the frames (one ``/VMC/Ext/T`` each) and how often a
frame's ``/VMC/Ext/T`` arrived before an earlier frame's (out of order).
``--work-ms`` adds that much busy work (CPU, holding the GIL) per datagram
in the handler, as an application that applies the pose there would;
``--rcvbuf`` sets the server socket's receive buffer (bytes; the kernel's
default otherwise, ``net.core.rmem_default``, capped by ``rmem_max``).

    python benchmarks/bench_vmc_receivers.py                        # print a markdown section
    python benchmarks/bench_vmc_receivers.py --repeat 2 --rcvbuf 0 4194304 --json benchmarks/results/bench_vmc_receivers.json
"""

from __future__ import annotations

import argparse
import asyncio
import platform
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from importlib.metadata import version
from typing import Any

from _results import add_json_option, write_results  # benchmarks/_results.py
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import AsyncIOOSCUDPServer, BlockingOSCUDPServer, ThreadingOSCUDPServer

SERVERS = ("blocking", "threading", "asyncio")


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class CountingDispatcher(Dispatcher):
    """A Dispatcher that counts datagrams, messages per address and frames, and the frames whose T arrived out of order."""

    def __init__(self, work_ms: float) -> None:
        super().__init__()
        self.lock = threading.Lock()
        self.datagrams = 0
        self.addresses: Counter[str] = Counter()
        self.last_t = float("-inf")
        self.out_of_order = 0
        self.work_s = work_ms / 1000.0
        self.set_default_handler(self._message)
        self.map("/VMC/Ext/T", self._time)

    def call_handlers_for_packet(self, data: bytes, client_address: tuple[str, int]) -> Any:
        with self.lock:
            self.datagrams += 1
        if self.work_s:
            end = time.perf_counter() + self.work_s
            while time.perf_counter() < end:
                pass
        return super().call_handlers_for_packet(data, client_address)

    def _message(self, address: str, *args: Any) -> None:
        with self.lock:
            self.addresses[address] += 1

    def _time(self, address: str, t: float) -> None:
        with self.lock:
            self.addresses[address] += 1
            if t < self.last_t:
                self.out_of_order += 1
            self.last_t = max(self.last_t, t)


REFERENCE = r"""
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
s.settimeout(30.0)  # until the first datagram
datagrams = frames = 0
try:
    while True:
        data = s.recv(65536)
        datagrams += 1
        frames += data.count(b"/VMC/Ext/T\0")
        s.settimeout(2.0)  # then until the hub has stopped sending
except socket.timeout:
    pass
print(datagrams, frames, flush=True)
"""
"""A receiver that counts datagrams and /VMC/Ext/T messages: prints its port, then the two counts once idle for 2 s."""


def run_server(kind: str, port: int, dispatcher: Dispatcher, stop: threading.Event, ready: threading.Event, rcvbuf: int) -> None:
    """Serve on 127.0.0.1:port until ``stop`` is set."""
    if kind == "asyncio":

        async def main() -> None:
            server = AsyncIOOSCUDPServer(("127.0.0.1", port), dispatcher, asyncio.get_running_loop())
            transport, _protocol = await server.create_serve_endpoint()
            if rcvbuf:
                transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            ready.set()
            while not stop.is_set():
                await asyncio.sleep(0.05)
            transport.close()

        asyncio.run(main())
        return
    cls = ThreadingOSCUDPServer if kind == "threading" else BlockingOSCUDPServer
    server = cls(("127.0.0.1", port), dispatcher)
    if rcvbuf:
        server.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    ready.set()
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    stop.wait()
    server.shutdown()
    server.server_close()


def measure(kind: str, seconds: float, work_ms: float, rcvbuf: int) -> dict[str, Any]:
    osc_port = free_port(socket.SOCK_DGRAM)
    dispatcher = CountingDispatcher(work_ms)
    stop, ready = threading.Event(), threading.Event()
    receiver = threading.Thread(target=run_server, args=(kind, osc_port, dispatcher, stop, ready, rcvbuf), daemon=True)
    receiver.start()
    ready.wait(10)
    ref = subprocess.Popen([sys.executable, "-c", REFERENCE], stdout=subprocess.PIPE, text=True)
    assert ref.stdout is not None
    ref_port = int(ref.stdout.readline())
    uri = f"osc://127.0.0.1:{osc_port}?profile=vmc&targets=127.0.0.1:{ref_port}"
    proc = subprocess.run(
        [sys.executable, "-m", "axisbridge", "serve", "--sink", uri, "--duration", str(seconds)], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise SystemExit(f"axisbridge serve exited {proc.returncode}: {proc.stderr}")
    sent_datagrams, sent_frames = map(int, ref.communicate(timeout=60)[0].split())
    stop.set()
    receiver.join(10)
    with dispatcher.lock:
        frames = dispatcher.addresses["/VMC/Ext/T"]
        return {
            "server": kind,
            "work_ms": work_ms,
            "rcvbuf": rcvbuf,
            "sent_frames": sent_frames,
            "sent_datagrams": sent_datagrams,
            "received_datagrams": dispatcher.datagrams,
            "received_frames": frames,
            "bone_messages": dispatcher.addresses["/VMC/Ext/Bone/Pos"],
            "frames_lost": sent_frames - frames,
            "out_of_order_frames": dispatcher.out_of_order,
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="how long the hub sends to each server")
    ap.add_argument(
        "--work-ms",
        type=float,
        nargs="+",
        default=[0.0, 1.0],
        help="busy work per received datagram in the handler, ms (each value is one run per server)",
    )
    ap.add_argument("--repeat", type=int, default=1, help="runs per server and work value")
    ap.add_argument(
        "--rcvbuf",
        type=int,
        nargs="+",
        default=[0],
        help="the server socket's SO_RCVBUF, bytes (0: the kernel's default; each value is one run)",
    )
    ap.add_argument("--servers", default=",".join(SERVERS), help=f"comma-separated, from {', '.join(SERVERS)}")
    add_json_option(ap)
    args = ap.parse_args()
    rows = [
        measure(kind, args.seconds, work, rcvbuf)
        for rcvbuf in args.rcvbuf
        for work in args.work_ms
        for _ in range(args.repeat)
        for kind in args.servers.split(",")
    ]
    print(f"## python-osc {version('python-osc')} receivers, VMC from axisbridge serve at 120 Hz ({args.seconds:g} s each)\n")
    print("| server | work/datagram ms | SO_RCVBUF | frames sent | frames received | datagrams sent | received | out-of-order frames |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['server']} | {r['work_ms']:g} | {r['rcvbuf'] or 'default'} | {r['sent_frames']} | {r['received_frames']} | {r['sent_datagrams']} | "
            f"{r['received_datagrams']} | {r['out_of_order_frames']} |"
        )
    print(f"\n{platform.python_implementation()} {platform.python_version()}, {platform.machine()}")
    if args.json:
        note = "Counts of frames and datagrams, not timings; the losses depend on the machine's load (load_average_1min)."
        write_results(args.json, {"rows": rows}, note, python_osc=version("python-osc"), seconds=args.seconds)


if __name__ == "__main__":
    main()

"""Throw random and mutated input at every network source of a running ``axisbridge serve``; check that it survives.

Starts ``axisbridge serve`` as a subprocess with every network source at once
on loopback ports, and a ZeroMQ sink:

* ``sensors+udp`` (datagrams of sensor packets),
* ``axis+tcp`` binary and string (clients of TCP servers this script runs),
* ``axis+udp`` binary and string (datagrams),
* ``zmq+tcp`` (subscribed to a PUB socket this script binds),
* ``hub+udp`` with ``crc8=0x07`` and an ``out=`` MCAP file in a temporary folder.

For ``--seconds`` it sends each source, in turn, random bytes and mutations
(bit flips, overwrites, truncations, short heads, insertions, duplicated and
deleted spans, 0xFF and 0x00 runs; ``tests/_mutations.py``) of valid input
from the project's own encoders and simulators, plus a few hand-made hostile
inputs (huge counts, a 5000-digit avatar index, type-confused payload
fields, a 64 KB datagram of 0xFD 0xFE). Then it checks that serve is still
running, sends good input to every source and waits until each one's frames
are published on the sink (for ``hub+udp``, which publishes no frames, until
the status topic counts the good frames), and prints what it sent and each
source's counters from the ``status`` topic.

Exit status: 0 when serve survived and every source published its good
input; 1 otherwise (the reason is printed). Run from the project root:

    python scripts/fuzz_serve.py [--seconds 60] [--seed 0] [--rate 300]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zmq
import zmq.asyncio

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from _mutations import mutate, random_ops  # noqa: E402  (the tests' mutations: one definition for both)

from axisbridge.data import demo_path  # noqa: E402
from axisbridge.formats.bvh import read_bvh  # noqa: E402
from axisbridge.model.frame import Frame  # noqa: E402
from axisbridge.model.presets import CALC_BONES_59  # noqa: E402
from axisbridge.protocols import axis_neuron as an  # noqa: E402
from axisbridge.protocols import payload as pl  # noqa: E402
from axisbridge.protocols.cobs import cobs_encode  # noqa: E402
from axisbridge.protocols.crc import crc32c, make_crc8  # noqa: E402
from axisbridge.protocols.sensor_packet import HEADER, MAGIC, encode_packet, encode_payload  # noqa: E402
from axisbridge.protocols.suit_frame import encode_suit_frame  # noqa: E402
from axisbridge_simulator import AxisNeuronSimulator  # noqa: E402
from axisbridge_simulator.sensors import SensorSimulation  # noqa: E402

SUIT_ID = 3
"""Suit id of the simulated sensor packets; the sensors+udp source takes only this suit's."""
CRC8 = 0x07
GOOD_TIMEOUT_S = 40.0
"""Seconds the good input of every source has to show up on the sink after the fuzzing."""


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------- valid input and hostile variants


class Inputs:
    """Valid wire input for every source, from the project's encoders and simulators, and hostile variants of it."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        take = read_bvh(demo_path()).slice(0, 240)
        self.sensor_sim = SensorSimulation(
            take, noise="realistic", seed=seed, tpose_seconds=2.5, transition_seconds=0.5, hub_id=SUIT_ID, loop=True
        )
        self.sensor_packets = [encode_packet(p) for p in self.sensor_sim.packets(count=240)]
        self.sensor_payloads = [encode_payload(p) for p in self.sensor_sim.packets(count=60)]
        axis = AxisNeuronSimulator(take, bvh_port=None, calc_port=None, avatars=2)
        self.axis_names = axis.names
        self.axis_rows = [axis.bvh_values(k) for k in range(2)]
        calc = take.slice(0, 20).to_calc()
        self.calc_values = an.calc_to_values(calc)
        self.take = take
        self.zmq_frame = 0
        self.skeleton_body = pl.finish(pl.encode_skeleton("upstream", take.skeleton, CALC_BONES_59, 0, 0, 0.0, 1, take.frame_time), 1)

    # -- good input
    def axis_binary(self, i: int) -> bytes:
        k = i % 2
        return an.encode_bvh_binary(self.axis_rows[k][i % len(self.axis_rows[k])], k, self.axis_names[k], i)

    def axis_string(self, i: int) -> bytes:
        k = i % 2
        return an.encode_string(self.axis_rows[k][i % len(self.axis_rows[k])], k, self.axis_names[k])

    def zmq_messages(self) -> list[tuple[bytes, bytes]]:
        """A skeleton, then one good bvh + calc frame of actor ``upstream``."""
        i = self.zmq_frame
        self.zmq_frame += 1
        calc = self.take.slice(i % 20, i % 20 + 1).to_calc()
        f = Frame(
            "upstream", self.take.skeleton, i, i * self.take.frame_time, time.time_ns(), self.take.motion[i % self.take.n_frames], calc
        )
        return [
            (b"skeleton/upstream", self.skeleton_body),
            (b"bvh/upstream", pl.finish(pl.encode_bvh(f, i), 1)),
            (b"calc/upstream", pl.finish(pl.encode_calc(f, i), 1)),
        ]

    def suit_frame(self, i: int) -> bytes:
        if i % 3:
            payload = bytes((i + j) & 0xFF for j in range(31))
            return encode_suit_frame(0x09, i & 0xFF, 0x5A, 0xC0, payload, crc_check=make_crc8(CRC8))
        return encode_suit_frame(0x01, i & 0xFF, 0xA0, 0xC0, bytes([0x10, 0xFE, 0xFD, i & 0xFF]), crc_check=make_crc8(CRC8))

    # -- hostile input
    def _mutated(self, data: bytes) -> bytes:
        return mutate(data, random_ops(self.rng))

    def _random(self, most: int = 2000) -> bytes:
        return self.rng.randbytes(self.rng.randrange(1, most))

    def sensor(self) -> tuple[str, bytes]:
        r = self.rng.random()
        if r < 0.2:
            return "random", self._random()
        if r < 0.5:
            return "mutated", self._mutated(self.rng.choice(self.sensor_packets))
        if r < 0.8:  # a damaged payload with its CRC made right, from the simulated suit: reaches the record parser and the solver
            raw = bytearray(self._mutated(self.rng.choice(self.sensor_payloads))[:-4])
            if len(raw) >= 6:
                raw[4:6] = SUIT_ID.to_bytes(2, "little")
            return "refit-crc", b"\x00" + cobs_encode(bytes(raw) + crc32c(bytes(raw)).to_bytes(4, "little")) + b"\x00"
        if r < 0.9:
            header = HEADER.pack(MAGIC, 1, 0, SUIT_ID, self.rng.randrange(256), 0, self.rng.getrandbits(32), self.rng.getrandbits(63))
            body = header + self.rng.randbytes(self.rng.randrange(60))
            return "header+records", b"\x00" + cobs_encode(body + crc32c(body).to_bytes(4, "little")) + b"\x00"
        return "concatenated", b"".join(self._mutated(self.rng.choice(self.sensor_packets)) for _ in range(5))

    def axis_binary_hostile(self) -> tuple[str, bytes]:
        r = self.rng.random()
        if r < 0.2:
            return "random", self._random()
        if r < 0.7:
            return "mutated", self._mutated(b"".join(self.axis_binary(self.rng.randrange(1000)) for _ in range(self.rng.randrange(1, 4))))
        if r < 0.85:  # a header announcing the most values a u16 / u32 count can
            head = bytearray(self.axis_binary(0)[:64])
            head[6:8] = b"\xff\xff"
            calc = bytearray(an.encode_calc_binary(self.calc_values[0], 0, "c", 0)[:64])
            calc[6:10] = self.rng.getrandbits(32).to_bytes(4, "little")
            return "huge count", bytes(head) + bytes(calc) + self._random(300)
        n = self.rng.randrange(1, 999)
        return "wrong count", an.encode_calc_binary(np.zeros(n), 1, "x", 1) + an.encode_bvh_binary(np.ones(n), 0, "y", 2)

    def axis_string_hostile(self) -> tuple[str, bytes]:
        r = self.rng.random()
        if r < 0.15:
            return "random", self._random()
        if r < 0.6:
            return "mutated", self._mutated(b"".join(self.axis_string(self.rng.randrange(1000)) for _ in range(self.rng.randrange(1, 3))))
        if r < 0.75:
            digits = str(self.rng.randrange(10)).encode() * self.rng.choice([11, 4301, 5000])
            return "long index", digits + b" walker " + self.axis_string(0).split(b" ", 2)[2]
        if r < 0.9:
            return "garbage glued", self._random(40) + self.axis_string(self.rng.randrange(1000))
        return "tokens", b" ".join(
            self.rng.choice([b"nan", b"inf", b"1e999", b"-0", b"||", b"\n", b"4294967296", b"\xff", b"0x1"]) for _ in range(300)
        )

    def zmq_hostile(self) -> tuple[str, list[bytes]]:
        good = self.zmq_messages()
        topic, body = self.rng.choice(good)
        r = self.rng.random()
        if r < 0.3:
            return "mutated", [topic, self._mutated(body)]
        if r < 0.7:  # a field of another type, nesting or size
            d = msgpack.unpackb(body, raw=False)
            key = self.rng.choice(list(d))
            d[key] = self.rng.choice(
                [
                    "x",
                    b"\x00",
                    None,
                    True,
                    -1,
                    2**64 - 1,
                    -(2**63),
                    float("inf"),
                    float("nan"),
                    [],
                    [[[[[]]]]],
                    {"a": [1, 2]},
                    ["j"] * 5000,
                    2**40,
                    "9" * 5000,
                    [1.0, "a"],
                    msgpack.ExtType(3, b"e"),
                ]
            )
            return f"field {key}", [topic, msgpack.packb(d, use_bin_type=True)]
        if r < 0.8:
            return "random", [topic, self._random()]
        if r < 0.9:
            return "topic", [self.rng.choice([b"bvh/", b"\xff\xfe", b"calc/" + self.rng.randbytes(8), b"skeleton/x/y"]), body]
        return "frames", [topic] * self.rng.choice([1, 3])

    def suit_hostile(self) -> tuple[str, bytes]:
        r = self.rng.random()
        if r < 0.05:
            return "fd fe flood", b"\xfd\xfe" * 32753
        if r < 0.3:
            return "random", self._random()
        if r < 0.6:
            return "fd fe soup", bytes(self.rng.choice(b"\xfd\xfe\xfd\xfe\x00\x09") for _ in range(self.rng.randrange(1, 8000)))
        return "mutated", self._mutated(b"".join(self.suit_frame(self.rng.randrange(1000)) for _ in range(self.rng.randrange(1, 5))))


# ---------------------------------------------------------------- the run


class Tcp:
    """A TCP server writing to every connected client (Axis Neuron's role)."""

    def __init__(self) -> None:
        self.writers: set[asyncio.StreamWriter] = set()
        self.server: asyncio.AbstractServer | None = None
        self.port = 0

    async def start(self) -> None:
        self.server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        self.port = self.server.sockets[0].getsockname()[1]

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.writers.add(writer)
        with contextlib.suppress(ConnectionError, asyncio.CancelledError):  # cancelled: the script is ending
            await reader.read()  # until the client goes
        self.writers.discard(writer)

    async def send(self, data: bytes) -> None:
        for w in list(self.writers):
            if w.is_closing():
                self.writers.discard(w)
                continue
            w.write(data)
            with contextlib.suppress(ConnectionError):
                await asyncio.wait_for(w.drain(), 1.0)

    async def stop(self) -> None:
        for w in self.writers:
            w.close()
        if self.server is not None:
            self.server.close()


class Watch:
    """Everything the sink publishes: per topic the count and the last time, and the last status."""

    def __init__(self, port: int) -> None:
        self.ctx = zmq.asyncio.Context()
        self.sub = self.ctx.socket(zmq.SUB)
        self.sub.setsockopt(zmq.SUBSCRIBE, b"")
        self.sub.setsockopt(zmq.LINGER, 0)
        self.sub.connect(f"tcp://127.0.0.1:{port}")
        self.last: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.status: dict[str, Any] = {}
        self.bad = 0

    async def run(self) -> None:
        while True:
            topic_b, body = await self.sub.recv_multipart()
            topic = topic_b.decode(errors="replace")
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self.last[topic] = time.monotonic()
            if topic == "status":
                try:
                    self.status = pl.decode(body)
                except ValueError:
                    self.bad += 1

    def published_since(self, topic: str, since: float) -> bool:
        return self.last.get(topic, -1.0) > since

    def close(self) -> None:
        self.sub.close(0)
        self.ctx.term()


async def fuzz(args: argparse.Namespace) -> int:
    rng_inputs = Inputs(args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="fuzz_serve_"))
    tcp_bin, tcp_str = Tcp(), Tcp()
    await tcp_bin.start()
    await tcp_str.start()
    udp = {k: free_port(socket.SOCK_DGRAM) for k in ("sensors", "axis_bin", "axis_str", "suit")}
    zctx = zmq.asyncio.Context()
    pub = zctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.setsockopt(zmq.SNDHWM, 100_000)
    zpub = pub.bind_to_random_port("tcp://127.0.0.1")
    zsink = free_port(socket.SOCK_STREAM)
    ft = 1 / 120
    sources = {
        "sensors+udp": f"sensors+udp://127.0.0.1:{udp['sensors']}?calibrate_seconds=1.5&actor=suit&suit_id={SUIT_ID}",
        "axis+tcp binary": f"axis+tcp://127.0.0.1:{tcp_bin.port}?format=binary&actor=tcpbin&frame_time={ft}&reconnect_max=0.5",
        "axis+tcp string": f"axis+tcp://127.0.0.1:{tcp_str.port}?format=string&actor=tcpstr&frame_time={ft}&reconnect_max=0.5",
        "axis+udp binary": f"axis+udp://127.0.0.1:{udp['axis_bin']}?format=binary&actor=udpbin&frame_time={ft}",
        "axis+udp string": f"axis+udp://127.0.0.1:{udp['axis_str']}?format=string&actor=udpstr&frame_time={ft}",
        "zmq+tcp": f"zmq+tcp://127.0.0.1:{zpub}",
        "hub+udp": f"hub+udp://127.0.0.1:{udp['suit']}?crc8=0x{CRC8:02x}&out={tmp / 'suit.mcap'}",
    }
    log_path = tmp / "serve.log"
    cmd = [sys.executable, "-m", "axisbridge", "serve", "--no-status", "--sink", f"zmq+tcp://127.0.0.1:{zsink}"]
    for uri in sources.values():
        cmd += ["--source", uri]
    log_file = open(log_path, "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, cwd=ROOT)
    watch = Watch(zsink)
    watching = asyncio.create_task(watch.run())
    udp_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent: dict[str, dict[str, int]] = {name: {} for name in sources}
    sent_bytes: dict[str, int] = dict.fromkeys(sources, 0)

    def note(name: str, case: str, size: int) -> None:
        sent[name][case] = sent[name].get(case, 0) + 1
        sent_bytes[name] += size

    def dgram(port: int, data: bytes) -> None:
        with contextlib.suppress(OSError):  # an oversized datagram is the sender's problem
            udp_sock.sendto(data[:65507], ("127.0.0.1", port))

    failure = ""
    try:
        print(f"serve: {' '.join(cmd[1:4])} ... ({len(sources)} sources, log {log_path})", flush=True)
        deadline = time.monotonic() + 60
        while not watch.status and time.monotonic() < deadline and proc.poll() is None:
            await asyncio.sleep(0.1)
        if not watch.status:
            failure = "serve published no status within 60 s"
            return 1
        # ---- fuzzing
        print(f"fuzzing for {args.seconds:.0f} s at about {args.rate} inputs/s ...", flush=True)
        end = time.monotonic() + args.seconds
        period = len(sources) / args.rate
        while time.monotonic() < end:
            if proc.poll() is not None:
                failure = f"serve exited with status {proc.returncode} during the fuzzing"
                return 1
            case, data = rng_inputs.sensor()
            dgram(udp["sensors"], data)
            note("sensors+udp", case, len(data))
            case, data = rng_inputs.axis_binary_hostile()
            await tcp_bin.send(data)
            note("axis+tcp binary", case, len(data))
            case, data = rng_inputs.axis_string_hostile()
            await tcp_str.send(data)
            note("axis+tcp string", case, len(data))
            case, data = rng_inputs.axis_binary_hostile()
            dgram(udp["axis_bin"], data)
            note("axis+udp binary", case, len(data))
            case, data = rng_inputs.axis_string_hostile()
            dgram(udp["axis_str"], data)
            note("axis+udp string", case, len(data))
            case, parts = rng_inputs.zmq_hostile()
            await pub.send_multipart(parts)
            note("zmq+tcp", case, sum(map(len, parts)))
            case, data = rng_inputs.suit_hostile()
            dgram(udp["suit"], data)
            note("hub+udp", case, len(data))
            await asyncio.sleep(period)
        alive = proc.poll() is None
        print(f"fuzzing done; serve {'is running' if alive else f'exited with status {proc.returncode}'}", flush=True)
        if not alive:
            failure = f"serve exited with status {proc.returncode}"
            return 1
        # ---- good input afterwards
        since = time.monotonic()
        suit_frames_before = _suit_frames(watch.status)
        expect: dict[str, Callable[[], bool]] = {
            "sensors+udp": lambda: watch.published_since("bvh/suit", since),
            "axis+tcp binary": lambda: watch.published_since("bvh/tcpbin", since),
            "axis+tcp string": lambda: watch.published_since("bvh/tcpstr", since),
            "axis+udp binary": lambda: watch.published_since("bvh/udpbin", since),
            "axis+udp string": lambda: watch.published_since("bvh/udpstr", since),
            "zmq+tcp": lambda: watch.published_since("bvh/upstream", since),
            "hub+udp": lambda: _suit_frames(watch.status) > suit_frames_before,
        }
        sensor_packets = iter(encode_packet(p) for p in rng_inputs.sensor_sim.packets())
        i = 0
        deadline = since + GOOD_TIMEOUT_S
        while not all(ok() for ok in expect.values()) and time.monotonic() < deadline and proc.poll() is None:
            for _ in range(2):  # 120 Hz of sensor packets: the solver calibrates on the simulated T-pose first
                dgram(udp["sensors"], next(sensor_packets))
            await tcp_bin.send(rng_inputs.axis_binary(i))
            await tcp_str.send(rng_inputs.axis_string(i))
            dgram(udp["axis_bin"], rng_inputs.axis_binary(i))
            dgram(udp["axis_str"], rng_inputs.axis_string(i))
            for topic, body in rng_inputs.zmq_messages():
                await pub.send_multipart([topic, body])
            dgram(udp["suit"], rng_inputs.suit_frame(i))
            i += 1
            await asyncio.sleep(1 / 60)
        await asyncio.sleep(1.5)  # one more status with the final counters
        missing = [name for name, ok in expect.items() if not ok()]
        _report(sources, sent, sent_bytes, watch, expect)
        if proc.poll() is not None:
            failure = f"serve exited with status {proc.returncode} after the fuzzing"
            return 1
        if missing:
            failure = f"no good input published by: {', '.join(missing)}"
            return 1
        return 0
    finally:
        watching.cancel()
        await asyncio.gather(watching, return_exceptions=True)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                code = proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
            print(f"serve stopped on SIGINT with status {code}")
        log_file.close()
        watch.close()
        udp_sock.close()
        pub.close(0)
        zctx.term()
        await tcp_bin.stop()
        await tcp_str.stop()
        errors = [line for line in log_path.read_text(errors="replace").splitlines() if "Traceback" in line or "failed" in line]
        print(f"serve log: {len(errors)} lines with 'Traceback' or 'failed'" + "".join(f"\n  {e[:200]}" for e in errors[:10]))
        if failure:
            print(f"FAIL: {failure}")
            print("last lines of the serve log:\n" + "\n".join(log_path.read_text(errors="replace").splitlines()[-25:]))


def _suit_frames(status: dict[str, Any]) -> int:
    return sum(int(s.get("frames", 0)) for name, s in status.get("source_stats", {}).items() if name.startswith("hub+udp"))


def _report(
    sources: dict[str, str],
    sent: dict[str, dict[str, int]],
    sent_bytes: dict[str, int],
    watch: Watch,
    expect: dict[str, Callable[[], bool]],
) -> None:
    stats = watch.status.get("source_stats", {})
    states = watch.status.get("sources", {})
    names = list(stats)
    print("\nper source: inputs sent (by case), bytes, good input published afterwards, counters from the status topic")
    for k, name in enumerate(sources):
        key = names[k] if k < len(names) else name
        counters = {c: v for c, v in stats.get(key, {}).items() if c != "state"}
        print(
            f"- {name} [{key}: {states.get(key, '?')}] sent {sum(sent[name].values())} inputs, {sent_bytes[name]:,} bytes "
            f"({', '.join(f'{c} {n}' for c, n in sorted(sent[name].items()))}); good input published: {expect[name]()}"
        )
        print(f"    {json.dumps(counters, sort_keys=True)}")
    actors = sorted({t.split("/", 1)[1] for t in watch.counts if t.startswith("bvh/")})
    print(
        f"topics published: {len(watch.counts)} ({len(actors)} actors); messages: {sum(watch.counts.values())}; "
        f"ingest_dropped: {watch.status.get('ingest_dropped')}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="how long to fuzz (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random inputs (default 0)")
    parser.add_argument("--rate", type=float, default=300.0, help="hostile inputs per second over all sources (default 300)")
    args = parser.parse_args()
    if not args.seconds > 0 or not args.rate > 0:
        parser.error("--seconds and --rate must be positive")
    return asyncio.run(fuzz(args))


if __name__ == "__main__":
    sys.exit(main())

"""Hub CPU cost: 8 actors at 120 Hz through the hub into a real ZeroMQ PUB sink.

Budget (issue "live hub"): under 10 % of one core. Each actor replays the
bundled demo take (59 joints) paced on absolute deadlines. Two cases:

* ``values+calc``: frames already carry both halves (an MCAP replay, a
  source that computes calc itself) -> the hub's own per-frame path:
  encode skeleton / bvh / calc once, fan out, ZeroMQ send.
* ``values only``: frames carry BVH values (an Axis Neuron BVH stream, a
  .bvh replay) -> plus the pipeline's causal ``LiveCalc`` per frame.

CPU is this process's user + system time (``resource.getrusage``) over the
run; one SUB subscriber runs in a child process (not counted).

    python benchmarks/bench_hub.py                                          # print a markdown section
    python benchmarks/bench_hub.py --json benchmarks/results/bench_hub.json  # also write the results as JSON
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import platform
import resource
import time
from collections.abc import AsyncIterator, Callable

from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from _timing import free_port

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.hub.hub import Hub
from axisbridge.hub.pipeline import Pipeline
from axisbridge.model.calc import CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.states import SourceState
from axisbridge.plugin import Source
from axisbridge.plugin.pacing import aligned_start
from axisbridge.plugin.registry import sink_from_uri
from axisbridge.take import Take


class TakeSource(Source):
    """One actor replaying ``take`` at ``rate`` Hz on absolute deadlines."""

    def __init__(self, take: Take, actor: str, rate: float, calc: CalcData | None) -> None:
        super().__init__()
        self.take, self.actor, self.rate = take, actor, rate
        self.name = actor
        self.frame_time = 1.0 / rate
        self.calc = calc  # the take's calc, shared by the actors like the take itself (None: values only)

    async def frames(self) -> AsyncIterator[Frame]:
        loop = asyncio.get_running_loop()
        self.state = SourceState.STREAMING
        t0, i, n = aligned_start(self.frame_time, loop.time()), 0, self.take.n_frames  # one grid, as replay: runs
        while True:
            delay = t0 + i * self.frame_time - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            k = i % n
            yield Frame(
                self.actor,
                self.take.skeleton,
                k,
                i * self.frame_time,
                time.time_ns(),
                self.take.motion[k],
                None if self.calc is None else self.calc.frame(k),
            )
            i += 1


def _subscriber(port: int, seconds: float, q: mp.Queue) -> None:
    import zmq

    ctx = zmq.Context()
    s = ctx.socket(zmq.SUB)
    s.setsockopt(zmq.SUBSCRIBE, b"")
    s.connect(f"tcp://127.0.0.1:{port}")
    n, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        if s.poll(100):
            s.recv_multipart()
            n += 1
    q.put(n)
    s.close(0)
    ctx.term()


def _start_subscriber(port: int, seconds: float) -> tuple[mp.Process, mp.Queue]:
    """The subscriber process (counts the messages it receives over ``seconds``) and the queue it answers on."""
    q: mp.Queue = mp.get_context("spawn").Queue()
    sub = mp.get_context("spawn").Process(target=_subscriber, args=(port, seconds, q))
    sub.start()
    return sub, q


async def _measured_window(seconds: float, frames_sent: Callable[[], int]) -> tuple[float, float, int]:
    """After 1 s of warm-up, this process's CPU seconds, wall seconds and frames sent over ``seconds``."""
    await asyncio.sleep(1.0)  # warm-up: converters built, subscriber connected
    r0, w0, n0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter(), frames_sent()
    await asyncio.sleep(seconds)
    r1, w1, n1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter(), frames_sent()
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), w1 - w0, n1 - n0


def _result(cpu: float, wall: float, frames: int, received: int, dropped: int) -> dict[str, float]:
    """One table row: CPU % of one core, frames/s, CPU us per frame, messages the subscriber got, frames dropped."""
    return {
        "cpu_pct": 100 * cpu / wall,
        "fps": frames / wall,
        "us_per_frame": 1e6 * cpu / max(frames, 1),
        "received": received,
        "dropped": dropped,
    }


async def measure(take: Take, actors: int, rate: float, with_calc: bool, seconds: float, body_only: bool = False) -> dict[str, float]:
    port = free_port()
    calc = take.to_calc() if with_calc else None
    sources = [TakeSource(take, f"actor{k}", rate, calc) for k in range(actors)]
    sink = sink_from_uri(f"zmq+tcp://127.0.0.1:{port}")
    sub, q = _start_subscriber(port, seconds + 3.0)
    hub = Hub(sources, [sink], freeze_gc=True, pipeline=Pipeline(body_only=body_only))  # as axisbridge serve runs it
    task = asyncio.create_task(hub.run(seconds + 1.0))
    cpu, wall, frames = await _measured_window(seconds, lambda: sum(a.frames for a in hub._actors.values()))
    await task
    sub.join()
    return _result(cpu, wall, frames, q.get(), sum(hub.status()["dropped"].values()))


async def measure_floor(take: Take, actors: int, rate: float, seconds: float) -> dict[str, float]:
    """The skeleton of any asyncio publisher, without the hub: the floor of this machine and interpreter.

    ``actors`` tasks wake on one deadline grid and queue a stamp; one task
    drains the queue and sends, per stamp, the demo frame's bvh and calc
    payloads (encoded once, ahead) on a pyzmq PUB socket to the same
    subscriber process. No Frame objects, no pipeline, no encoding.
    """
    import zmq

    from axisbridge.protocols import payload

    port = free_port()
    frame = Frame("actor0", take.skeleton, 0, 0.0, time.time_ns(), take.motion[0], take.to_calc().frame(0))
    payloads = [
        (b"bvh/actor0", payload.finish(payload.encode_bvh(frame, 0), 0)),
        (b"calc/actor0", payload.finish(payload.encode_calc(frame, 0), 0)),
    ]
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(f"tcp://127.0.0.1:{port}")
    sub, q = _start_subscriber(port, seconds + 3.0)
    ticks: asyncio.Queue[int] = asyncio.Queue()
    loop = asyncio.get_running_loop()
    period = 1.0 / rate

    async def waker() -> None:
        t0, i = aligned_start(period, loop.time()), 0
        while True:
            delay = t0 + i * period - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            ticks.put_nowait(time.time_ns())
            i += 1

    sent = [0]

    async def sender() -> None:
        while True:
            batch = [await ticks.get()]
            while not ticks.empty():
                batch.append(ticks.get_nowait())
            for _ in batch:
                for topic, body in payloads:
                    pub.send(topic, zmq.SNDMORE | zmq.NOBLOCK)
                    pub.send(body, zmq.NOBLOCK)
                sent[0] += 1

    tasks = [asyncio.create_task(waker()) for _ in range(actors)] + [asyncio.create_task(sender())]
    cpu, wall, frames = await _measured_window(seconds, lambda: sent[0])
    for t in tasks:
        t.cancel()
    for result in await asyncio.gather(*tasks, return_exceptions=True):
        if isinstance(result, BaseException) and not isinstance(result, asyncio.CancelledError):
            raise result  # a failed sender must not pass for an idle floor
    sub.join()
    pub.close(0)
    ctx.term()
    return _result(cpu, wall, frames, q.get(), 0)


CPU_TARGET = 2.0
"""The project's target: the hub's CPU at most this multiple of the floor's, 8 actors at 120 Hz."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actors", type=int, default=8)
    ap.add_argument("--rate", type=float, default=120.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    add_json_option(ap)
    args = ap.parse_args()
    take = read_bvh(demo_path())
    rows = []
    r = floor = asyncio.run(measure_floor(take, args.actors, args.rate, args.seconds))
    rows.append(
        f"| floor: bare asyncio + pyzmq, no hub (pre-encoded payloads) | {r['fps']:.0f} | {r['cpu_pct']:.1f} % | {r['us_per_frame']:.0f} | | {r['received']} | {r['dropped']} |"
    )
    numbers = [{"case": "floor", "frames_carry": "pre-encoded payloads, no hub", **_units(r)}]
    cases = (
        ("values+calc (hub path: encode once, fan out, ZeroMQ)", True, False),
        ("values only (+ pipeline LiveCalc per frame)", False, False),
        ('values only, `calc_bones = "body"` (LiveCalc of the 21 body segments)', False, True),
    )
    for label, with_calc, body_only in cases:
        r = asyncio.run(measure(take, args.actors, args.rate, with_calc, args.seconds, body_only))
        ratio = r["cpu_pct"] / floor["cpu_pct"]
        verdict = f" (<= {CPU_TARGET:g}x {'PASS' if ratio <= CPU_TARGET else 'FAIL'})"
        rows.append(
            f"| {label} | {r['fps']:.0f} | {r['cpu_pct']:.1f} % | {r['us_per_frame']:.0f} | {ratio:.2f}x{verdict} | {r['received']} | {r['dropped']} |"
        )
        numbers.append({"case": "hub", "frames_carry": label, **_units(r), "cpu_over_floor": ratio})
    text = "\n".join(
        [
            f"## Hub CPU, {args.actors} actors x {args.rate:.0f} Hz ({time.strftime('%Y-%m-%d')})",
            "",
            f"`python benchmarks/bench_hub.py` on {platform.machine()} {platform.python_implementation()} {platform.python_version()}, "
            f"{mp.cpu_count()} cores; {args.seconds:.0f} s measured after 1 s warm-up; demo take (59 joints); one ZeroMQ PUB sink with one SUB "
            "subscriber in another process (not counted). CPU = hub process user+sys time / wall time (one core = 100 %). "
            "The floor row is the skeleton of any asyncio publisher of this rate (wake-ups on one grid, a queue, two ZeroMQ sends a "
            "frame of payloads encoded once ahead), measured in the same run.",
            "",
            "| frames carry | frames/s | CPU (one core) | us CPU / frame | CPU / floor | messages received | dropped |",
            "|---|---|---|---|---|---|---|",
            *rows,
            "",
        ]
    )
    print(text)
    if args.json is not None:
        write_results(
            args.json,
            {"actors": args.actors, "rate_hz": args.rate, "seconds": args.seconds, "cases": numbers},
            f"{TIMING_NOTE} CPU is the hub process's user + system time over {args.seconds:g} s after 1 s of warm-up.",
        )


def _units(r: dict[str, float]) -> dict[str, float]:
    """One row of :func:`_result` with each number's unit in its key."""
    return {
        "frames_per_s": r["fps"],
        "cpu_pct_of_a_core": r["cpu_pct"],
        "cpu_us_per_frame": r["us_per_frame"],
        "messages_received": r["received"],
        "frames_dropped": r["dropped"],
    }


if __name__ == "__main__":
    main()

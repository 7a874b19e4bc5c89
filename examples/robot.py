"""A robot control loop fed by an axisbridge hub: joint angles to a callback at a fixed rate.

    python examples/robot.py [ENDPOINT] [--rate 50] [--actor NAME] [--count N] [--json]

Subscribes to ``skeleton/`` and ``calc/`` (default ``tcp://127.0.0.1:7100``),
keeps only the newest calc frame, and calls the callback at ``--rate`` Hz on
absolute deadlines (``start + k / rate`` on the monotonic clock, so a slow
callback never makes the loop drift; a tick missed by more than a period is
skipped, not run late). Needs only pyzmq, msgpack and numpy; use it as a
module: ``run(endpoint, callback, rate=50.0)``.

The angles (radians, :data:`ANGLES`), from one calc frame (docs/protocol.md):

* ``<side>_elbow_flexion``: the angle between the upper arm (Arm -> ForeArm
  joint positions, calc ``X``) and the forearm (ForeArm -> Hand); 0 with the
  arm straight, pi/2 at a right angle, never negative (the unsigned angle
  between the two segments, twist excluded).
* ``<side>_knee_flexion``: the same for the thigh (UpLeg -> Leg) and the shank
  (Leg -> Foot).
* ``heading``: the compass heading of the pelvis: its face direction (the
  Hips bone's Z axis, ``R(Q) (0, 0, 1)`` in BVH axes: X north, Y up, Z east)
  projected onto the floor, ``atan2(east, north)``: 0 facing north, +pi/2
  facing east (clockwise seen from above), in (-pi, pi].
* ``head_yaw``: the head's heading (its Z axis the same way) minus the
  pelvis's, wrapped to (-pi, pi]: positive with the head turned to the
  performer's right.

An angle whose bones the calc frame lacks is left out of the dict.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import zmq

FLEXIONS = {
    "right_elbow_flexion": ("RightArm", "RightForeArm", "RightHand"),
    "left_elbow_flexion": ("LeftArm", "LeftForeArm", "LeftHand"),
    "right_knee_flexion": ("RightUpLeg", "RightLeg", "RightFoot"),
    "left_knee_flexion": ("LeftUpLeg", "LeftLeg", "LeftFoot"),
}
"""Angle name -> the three calc bones (proximal joint, hinge joint, distal joint) whose positions make the two segments."""
ANGLES = (*FLEXIONS, "heading", "head_yaw")


@dataclass(frozen=True)
class Sample:
    """What the callback gets at each tick."""

    tick: int  # index of the deadline this call is for: start + tick / rate (skipped ticks leave gaps)
    actor: str
    frame: int  # the source frame the angles come from (the newest received)
    t: float  # its time on the source's timeline, s
    epoch: int  # changes at every break of the stream (a loop, a reconnect)
    angles: dict[str, float]  # radians, see ANGLES


def flexion(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """The angle (radians, 0..pi) between segment a->b and segment b->c: 0 when they are in line."""
    u, v = b - a, c - b
    return math.atan2(float(np.linalg.norm(np.cross(u, v))), float(np.dot(u, v)))  # accurate near 0 and pi, unlike acos


def face_heading(q: np.ndarray) -> float:
    """Compass heading (radians, 0 north, +pi/2 east) of the bone Z axis of quaternion q = (s, x, y, z), global BVH axes."""
    s, x, y, z = (float(c) for c in q)
    north = 2.0 * (x * z + s * y)  # third column of R(q): R(q) (0, 0, 1) = (north, up, east)
    east = 1.0 - 2.0 * (x * x + y * y)
    return math.atan2(east, north)


def wrap(angle: float) -> float:
    """``angle`` wrapped to (-pi, pi]."""
    w = math.remainder(angle, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def joint_angles(bones: list[str], X: np.ndarray, Q: np.ndarray) -> dict[str, float]:
    """The :data:`ANGLES` of one calc frame: ``X`` (n, 3) joint positions (m, N-E-D), ``Q`` (n, 4) global orientations (s, x, y, z)."""
    index = {name: i for i, name in enumerate(bones)}
    out: dict[str, float] = {}
    for name, (a, b, c) in FLEXIONS.items():
        if a in index and b in index and c in index:
            out[name] = flexion(X[index[a]], X[index[b]], X[index[c]])
    if "Hips" in index:
        out["heading"] = face_heading(Q[index["Hips"]])
        if "Head" in index:
            out["head_yaw"] = wrap(face_heading(Q[index["Head"]]) - out["heading"])
    return out


class Pacer:
    """Absolute deadlines ``start + k / rate`` on ``clock``: :meth:`wait` sleeps until the next one and returns its k.

    A deadline already more than one period past is skipped (its k is never
    returned): the loop catches up instead of running a burst of late ticks.
    """

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be positive, got {rate!r} Hz")
        self.period = 1.0 / rate
        self.clock, self.sleep = clock, sleep
        self.start = clock()
        self.k = 0
        self.skipped = 0

    def next_deadline(self) -> float:
        return self.start + self.k * self.period

    def wait(self) -> int:
        """Sleep until deadline k (at once when it has passed); return k and move on to k + 1."""
        now = self.clock()
        late = now - self.next_deadline()
        if late > self.period:
            missed = int(late / self.period)
            self.k += missed
            self.skipped += missed
        delay = self.next_deadline() - now
        if delay > 0:
            self.sleep(delay)
        k = self.k
        self.k += 1
        return k


def _floats(raw: bytes, width: int) -> np.ndarray:
    return np.frombuffer(raw, dtype="<f4").reshape(-1, width).astype(np.float64)


class Newest:
    """A SUB socket on skeleton/ and calc/ that keeps only the newest calc frame of one actor (the first seen unless named)."""

    def __init__(self, endpoint: str, actor: str | None = None, context: zmq.Context[Any] | None = None) -> None:
        self.actor = actor
        self.calc_bones: dict[str, list[str]] = {}  # actor -> the calc bone order of its skeleton/
        self.latest: dict[str, Any] | None = None
        self.sock = (context or zmq.Context.instance()).socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        for prefix in (b"skeleton/", b"calc/"):
            self.sock.setsockopt(zmq.SUBSCRIBE, prefix if actor is None else prefix + actor.encode())
        self.sock.connect(endpoint)

    def take(self, payload: Mapping[str, Any], kind: str) -> None:
        actor = payload["actor"]
        if kind == "skeleton":
            self.calc_bones[actor] = list(payload.get("calc_bones") or [])
        elif actor in self.calc_bones and (self.actor is None or actor == self.actor):
            self.actor = actor
            self.latest = dict(payload)

    def drain(self, timeout: float) -> None:
        """Receive every message waiting, then any arriving within ``timeout`` seconds, keeping the newest calc frame."""
        end = time.monotonic() + timeout
        while self.sock.poll(max(0, int((end - time.monotonic()) * 1000))):
            while True:
                try:
                    topic, body = self.sock.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                self.take(msgpack.unpackb(body), topic.decode().split("/", 1)[0])

    def sample(self, tick: int) -> Sample | None:
        msg = self.latest
        if msg is None or self.actor is None:
            return None
        n = int(msg["bones"])
        names = self.calc_bones[self.actor]
        bones = names if len(names) == n else [f"bone{i + 1:02d}" for i in range(n)]
        angles = joint_angles(bones, _floats(msg["X"], 3), _floats(msg["Q"], 4))
        return Sample(tick, self.actor, int(msg["frame"]), float(msg["t"]), int(msg.get("epoch", 0)), angles)

    def close(self) -> None:
        self.sock.close()


def run(endpoint: str, callback: Callable[[Sample], None], rate: float = 50.0, actor: str | None = None, count: int | None = None) -> int:
    """Call ``callback`` at ``rate`` Hz with the newest frame's angles, ``count`` times (None: until interrupted).

    No call is made before the first calc frame (after its skeleton) has
    arrived. Returns the number of deadlines skipped because the callback or
    the machine was late.
    """
    newest = Newest(endpoint, actor)
    try:
        while newest.latest is None:
            newest.drain(0.1)
        pacer = Pacer(rate)
        calls = 0
        while count is None or calls < count:
            newest.drain(max(0.0, pacer.next_deadline() - time.monotonic()))
            tick = pacer.wait()
            newest.drain(0.0)  # anything that arrived during the last moments
            sample = newest.sample(tick)
            assert sample is not None
            callback(sample)
            calls += 1
        return pacer.skipped
    finally:
        newest.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("endpoint", nargs="?", default="tcp://127.0.0.1:7100")
    ap.add_argument("--rate", type=float, default=50.0, help="callbacks per second (default 50)")
    ap.add_argument("--actor", help="the actor to follow (default: the first seen)")
    ap.add_argument("--count", type=int, help="stop after this many callbacks")
    ap.add_argument("--json", action="store_true", help="print one JSON object per callback")
    args = ap.parse_args()
    if args.rate <= 0:
        ap.error("--rate must be positive")

    def show(s: Sample) -> None:
        if args.json:
            print(
                json.dumps({"tick": s.tick, "actor": s.actor, "frame": s.frame, "t": s.t, "epoch": s.epoch, "angles": s.angles}), flush=True
            )
        else:
            degrees = "  ".join(f"{k} {math.degrees(v):7.1f}" for k, v in s.angles.items())
            print(f"{s.actor} frame {s.frame} t {s.t:8.3f} s  {degrees}  (degrees)", flush=True)

    try:
        skipped = run(args.endpoint, show, args.rate, args.actor, args.count)
    except KeyboardInterrupt:
        return
    if skipped:
        print(f"robot: {skipped} ticks skipped (late)", file=sys.stderr)


if __name__ == "__main__":
    main()

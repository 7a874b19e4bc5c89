"""examples/robot.py: joint angles at a fixed rate from a real ``axisbridge serve``, checked against the BVH frames.

The example computes its angles from ``calc/`` (joint positions X, global
orientations Q); the test computes them again from the ``bvh/`` messages of
the same frames (local Euler angles, forward kinematics with scipy), as a
Python subscriber received them.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from types import ModuleType
from typing import Any

import msgpack
import numpy as np
import pytest
from _entrypoints import ROOT
from _hubproc import DEMO_ACTOR, recording, serve_demo
from _sockets import free_port
from scipy.spatial.transform import Rotation

SCRIPT = ROOT / "examples" / "robot.py"


@pytest.fixture(scope="module")
def robot() -> ModuleType:
    spec = importlib.util.spec_from_file_location("axisbridge_robot_example", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


class FakeClock:
    """A clock the test moves: ``sleep`` advances it, ``work`` stands for time spent in a callback."""

    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


def test_pacer_keeps_absolute_deadlines_and_skips_missed_ones(robot: ModuleType) -> None:
    clock = FakeClock()
    pacer = robot.Pacer(50.0, clock=clock, sleep=clock.sleep)
    ticks, times = [], []
    for work in (0.0, 0.005, 0.012, 0.0, 0.065, 0.0, 0.0):  # seconds of work after each tick; 65 ms misses 3 deadlines
        ticks.append(pacer.wait())
        times.append(clock.now)
        clock.now += work
    assert ticks == [0, 1, 2, 3, 4, 7, 8]
    assert pacer.skipped == 2
    assert times == pytest.approx([100.0, 100.02, 100.04, 100.06, 100.08, 100.145, 100.16])  # tick 7 (100.14) at once, 5 ms late
    with pytest.raises(ValueError, match="rate must be positive"):
        robot.Pacer(0.0)


def _global_pose(skeleton: dict[str, Any], values: np.ndarray) -> tuple[np.ndarray, list[Rotation]]:
    """Joint positions (cm, BVH axes) and global rotations from one BVH MOTION line (SPEC section 2)."""
    positions, rotations, k = np.zeros((len(skeleton["joints"]), 3)), [], 0
    for j, (parent, offset, channels) in enumerate(zip(skeleton["parents"], skeleton["offsets"], skeleton["channels"])):
        local_t, order, angles = np.array(offset, dtype=float), "", []
        for name in channels:
            if name.endswith("position"):
                local_t["XYZ".index(name[0])] = values[k]
            else:
                order += name[0]
                angles.append(values[k])
            k += 1
        local_r = Rotation.from_euler(order, angles, degrees=True) if order else Rotation.identity()  # upper case: intrinsic, left to right
        if parent < 0:
            positions[j], rotations_j = local_t, local_r
        else:
            positions[j] = positions[parent] + rotations[parent].apply(local_t)
            rotations_j = rotations[parent] * local_r
        rotations.append(rotations_j)
    return positions, rotations


def _expected(skeleton: dict[str, Any], values: np.ndarray) -> dict[str, float]:
    pos, rot = _global_pose(skeleton, values)
    at = {name: i for i, name in enumerate(skeleton["joints"])}

    def bend(a: str, b: str, c: str) -> float:
        u, v = pos[at[b]] - pos[at[a]], pos[at[c]] - pos[at[b]]
        return math.acos(np.clip(np.dot(u, v) / np.linalg.norm(u) / np.linalg.norm(v), -1.0, 1.0))

    def heading(joint: str) -> float:
        north, _up, east = rot[at[joint]].apply([0.0, 0.0, 1.0])  # the bone's face direction, BVH axes
        return math.atan2(east, north)

    yaw = heading("Head") - heading("Hips")
    return {
        "right_elbow_flexion": bend("RightArm", "RightForeArm", "RightHand"),
        "left_elbow_flexion": bend("LeftArm", "LeftForeArm", "LeftHand"),
        "right_knee_flexion": bend("RightUpLeg", "RightLeg", "RightFoot"),
        "left_knee_flexion": bend("LeftUpLeg", "LeftLeg", "LeftFoot"),
        "heading": heading("Hips"),
        "head_yaw": math.atan2(math.sin(yaw), math.cos(yaw)),
    }


def test_robot_example_calls_back_at_its_rate_with_the_angles_of_the_newest_frames(robot: ModuleType) -> None:
    port = free_port()
    endpoint = f"tcp://127.0.0.1:{port}"
    samples: list[Any] = []
    with serve_demo(port) as hub, recording(port) as rec:
        rec.wait_for("bvh/", hub)
        skipped = robot.run(endpoint, samples.append, rate=50.0, count=25)
        script = subprocess.run(
            [sys.executable, str(SCRIPT), endpoint, "--count", "5", "--json"], capture_output=True, text=True, timeout=60
        )
    assert script.returncode == 0, script.stderr
    printed = [json.loads(line) for line in script.stdout.splitlines()]

    decoded = [(topic, msgpack.unpackb(body)) for topic, body in rec.messages]
    skeleton = next(d for t, d in decoded if t == f"skeleton/{DEMO_ACTOR}")
    bvh = {(d["epoch"], d["frame"]): np.frombuffer(d["values"], "<f4").astype(float) for t, d in decoded if t == f"bvh/{DEMO_ACTOR}"}

    assert len(samples) == 25 and [s.tick for s in samples] == sorted({s.tick for s in samples})
    assert samples[-1].tick == 24 + skipped
    assert len(printed) == 5 and [p["tick"] for p in printed] == sorted({p["tick"] for p in printed})
    bends = []
    for s in [*samples, *(robot.Sample(p["tick"], p["actor"], p["frame"], p["t"], p["epoch"], p["angles"]) for p in printed)]:
        assert s.actor == DEMO_ACTOR and set(s.angles) == set(robot.ANGLES)
        want = _expected(skeleton, bvh[s.epoch, s.frame])
        for name, value in want.items():
            assert s.angles[name] == pytest.approx(value, abs=1e-4), (name, s.frame)
        bends.append(want["right_knee_flexion"])
    assert max(bends) - min(bends) > 0.05  # the walk bends the knee: the angles moved between callbacks
    order = [(s.epoch, s.frame) for s in samples]
    assert order == sorted(order)  # the newest frame, never an older one

"""The stance tracker alone, fed the true poses of walks, hops and a seated subject: which contact point it pins,
and the hip it places.

The bundled demo walk rolls on the heels and toes its capture planted, and
often the still one is not the lower of a foot's two points; the generated
walk (simulator/gait.py) rolls on still heel and toe rockers. The truth's
own hip acceleration (second difference) stands in for the pelvis module's
accelerometer.
"""

from __future__ import annotations

import numpy as np
import pytest
from _motions import G_CM_S2, centre_of_mass, hop_flights, hop_take, sit_take, slide_take

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.kinematics.rotations import quat_conj, quat_mul, quat_to_rotvec
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.solver.stance import AIRBORNE_S, HOLD_MAX_S, StanceTracker
from axisbridge.take import Take
from axisbridge_simulator.gait import walk_take


def _follow(take: Take, step: int = 1, accel: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, StanceTracker]:
    """Feed every ``step``-th frame of ``take``: (hip placed, true hip, true point speeds cm/s per frame fed) and the tracker."""
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    pos, quat = pos[::step], quat[::step]
    dt = take.frame_time * step
    hip = pos[:, 0]
    hip_accel = np.zeros_like(hip)
    hip_accel[1:-1] = (hip[2:] - 2 * hip[1:-1] + hip[:-2]) / dt**2
    tracker = StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    tracker.reset((float(hip[0, 0]), float(hip[0, 2])))
    placed, pins = [], []
    for i in range(len(hip)):
        placed.append(tracker.update(pos[i] - hip[i], quat[i], dt, hip_accel[i] if accel else None))
        pins.append(tracker.pin)
    speeds = np.linalg.norm(np.diff(tracker.points(pos, quat), axis=0), axis=-1) / dt  # (frames - 1, 4): truth's points
    pinned = speeds[np.arange(len(speeds)), np.array(pins[1:])]
    return np.array(placed), hip, np.stack([pinned, speeds.min(axis=1)], axis=1), tracker


@pytest.mark.parametrize(("take_name", "step", "end_cm"), [("demo", 1, 2.0), ("walk", 1, 3.0), ("walk", 2, 3.0)])
def test_fed_the_true_poses_the_tracker_pins_a_still_point_and_follows_the_hip(take_name: str, step: int, end_cm: float) -> None:
    # fed the truth's own poses: the pinned point moves within 6 cm/s of the truth's slowest contact point in at
    # least 98.5 % of the frame steps, the hip ends within end_cm (cm) of the truth's horizontal path, and its height
    # within 3 cm
    take = read_bvh(demo_path()) if take_name == "demo" else walk_take(10.0, seed=2)
    placed, hip, speeds, tracker = _follow(take, step)
    near_slowest = speeds[:, 0] <= speeds[:, 1] + 6.0
    assert near_slowest.mean() > 0.985, near_slowest.mean()
    err = placed[:, [0, 2]] - hip[:, [0, 2]]
    assert np.linalg.norm(err[-1] - err[0]) < end_cm, err[-1]
    assert np.abs(placed[:, 1] - hip[:, 1]).max() < 3.0  # the lowest point on the floor: the truth's feet within 2.2 cm of it
    assert tracker.switches > 10  # it rolled heel to toe, foot to foot


def test_a_still_subject_does_not_move_and_the_pin_does_not_hop() -> None:
    sk = axis_neuron_skeleton()
    pos, quat = forward_kinematics(sk, np.zeros((1, sk.n_channels)))
    rng = np.random.default_rng(3)
    tracker = StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    tracker.reset((10.0, -5.0))
    rel = pos[0] - pos[0, 0]
    # 5 s at 120 Hz, each joint shaking by 0.05 mm and the accelerometer by 2 cm/s^2
    for _ in range(600):
        hip = tracker.update(rel + rng.normal(0.0, 0.005, rel.shape), quat[0], 1 / 120, rng.normal(0.0, 2.0, 3))
    assert np.hypot(hip[0] - 10.0, hip[2] + 5.0) < 1.0
    assert tracker.switches <= 2
    assert tracker.stance in ("left", "right")


@pytest.mark.parametrize("name", ["tau_s", "hold_tau_s"])
def test_a_bad_time_constant_is_refused(name: str) -> None:
    sk = axis_neuron_skeleton()
    with pytest.raises(ValueError, match=name):
        StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot")), **{name: 0.0})


def _feed(take: Take, gyro: bool = True) -> tuple[np.ndarray, np.ndarray, StanceTracker, list[str]]:
    """Feed every frame of ``take`` with the truth's hip acceleration (second difference) and, when ``gyro``, the
    pelvis' angular rate: (hip placed, true hip), the tracker and its mode after each frame."""
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    dt = take.frame_time
    hip = pos[:, 0]
    accel = np.zeros_like(hip)
    accel[1:-1] = (hip[2:] - 2 * hip[1:-1] + hip[:-2]) / dt**2
    rate = np.zeros_like(hip)
    rate[1:] = quat_to_rotvec(quat_mul(quat_conj(quat[:-1, 0]), quat[1:, 0])) / dt
    tracker = StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    tracker.reset((float(hip[0, 0]), float(hip[0, 2])))
    placed, modes = [], []
    for i in range(len(hip)):
        placed.append(tracker.update(pos[i] - hip[i], quat[i], dt, accel[i], rate[i] if gyro else None))
        modes.append(tracker.mode)
    return np.array(placed), hip, tracker, modes


@pytest.mark.parametrize(
    "hop",
    [
        # two forward hops (0.37 s of flight each, 44 cm forward and 16 cm up), the feet swinging forward and back
        dict(),
        # two tuck jumps: the feet pulled up 35 cm, at the top the hip near still and the feet still relative to it,
        # the legs' pull on the pelvis taking its force over the flight's limit in the air
        dict(tuck_cm=35.0, forward_cm_s=30.0),
    ],
    ids=["hop", "tuck jump"],
)
def test_in_a_flight_the_hip_flies_its_ballistic_path_and_lands_on_it(hop: dict[str, float]) -> None:
    # in the air no contact point is still and the centre of mass is in free fall, the pelvis moved by the legs;
    # the hip must neither freeze nor ride the swinging or tucked feet, no point is pinned in the air, and the
    # take-off's push (the pelvis' force still over the flight's limit as the feet leave the floor) does not slow it
    take = hop_take(hops=2, **hop)
    placed, hip, tracker, modes = _feed(take, gyro=False)
    err = placed - hip
    err -= err[0]
    for first, last in hop_flights(take):
        landing = err[last + 1] - err[first - 1]
        assert np.linalg.norm(landing) < 1.0, (first, landing)  # cm
        air = np.abs(err[first : last + 1] - err[first - 1]).max(axis=0)
        assert air.max() < 1.0, (first, air)
        assert "contact" not in modes[first : last + 1], (first, modes[first : last + 1])
    path, true_path = (float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in (placed, hip))
    assert abs(path - true_path) < 0.05 * true_path, (path, true_path)
    in_air = sum(b - a + 1 for a, b in hop_flights(take))
    assert tracker.frames_by_mode["flight"] >= 0.9 * in_air, (tracker.frames_by_mode, in_air)


def test_an_accelerometer_kick_while_standing_does_not_fly_the_hip_away() -> None:
    # standing still, the pelvis accelerometer reads 1 g up for 0.1 s (a knock): the held velocity carries the hip
    # up and off the floor; a hold whose feet are off the floor flies on only while the force would let it
    # (stance.AIRBORNE_S at most), then the still points bring it back down
    sk = axis_neuron_skeleton()
    pos, quat = forward_kinematics(sk, np.zeros((1, sk.n_channels)))
    rel = pos[0] - pos[0, 0]
    tracker = StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    dt = 1 / 120
    kick = np.array([0.0, G_CM_S2, 0.0])
    height = np.array([tracker.update(rel, quat[0], dt, kick if 120 <= i < 132 else np.zeros(3))[1] for i in range(600)])
    height -= height[0]
    assert 0 < tracker.frames_by_mode["flight"] <= AIRBORNE_S / dt + 1, tracker.frames_by_mode  # it flew, not longer
    assert tracker.frames_by_mode["hold"] <= HOLD_MAX_S / dt + 1, tracker.frames_by_mode
    assert height.max() < 60.0, height.max()  # cm: the kick's 98 cm/s for at most a flight and a hold
    assert np.abs(height[132 + int(1.5 / dt) :]).max() < 0.5, height[132:].max()  # back on the floor within 1.5 s


@pytest.mark.parametrize("hop", [dict(), dict(tuck_cm=35.0, forward_cm_s=30.0)], ids=["hop", "tuck jump"])
def test_in_the_test_hops_the_centre_of_mass_is_ballistic_and_the_pelvis_is_not(hop: dict[str, float]) -> None:
    # the takes above are physical: in the air the centre of mass falls at g with its horizontal velocity held (a
    # check of hop_take's own construction, which moves the hip against centre_of_mass), while the legs' swing and
    # tuck move the pelvis against it (its acceleration 2-4 m/s^2 off free fall, so the pelvis alone tells no flight)
    take = hop_take(hops=1, **hop)
    pos, quat = forward_kinematics(take.skeleton, take.motion)
    centre = centre_of_mass(take.skeleton, pos, quat)
    ((first, last),) = hop_flights(take)
    t = np.arange(first, last + 1) * take.frame_time

    def off_free_fall(path: np.ndarray) -> float:
        """How far the path's acceleration over the flight (a fitted parabola) is from free fall (cm/s^2)."""
        accel = 2.0 * np.polyfit(t, path[first : last + 1], 2)[0]
        return float(np.abs(accel - [0.0, -G_CM_S2, 0.0]).max())

    assert off_free_fall(centre) < 1.0
    assert off_free_fall(pos[:, 0]) > 150.0


def test_a_seated_subject_swinging_the_legs_does_not_move_the_hip() -> None:
    # seated on a stool, the feet dangling and swinging: no contact point is still, the pelvis is; the hip stays
    placed, hip, tracker, _ = _feed(sit_take(seconds=20.0))
    err = placed - hip
    err -= err[0]
    assert np.abs(err[:, [0, 2]]).max() < 5.0, np.abs(err).max(axis=0)  # cm over 20 s
    assert np.abs(err[:, 1]).max() < 5.0
    assert tracker.frames_by_mode["hold"] > 0.3 * len(placed)


def test_a_slip_of_both_feet_moves_the_hip_with_the_pelvis_accelerometer() -> None:
    # standing, then the whole body slips 30 cm sideways in 0.3 s, the feet with it: no point is still, and pinning
    # one would hold the hip where the slip began
    placed, hip, tracker, _ = _feed(slide_take(slide_cm=30.0, slide_s=0.3), gyro=False)
    err = placed - hip
    err -= err[0]
    assert np.abs(err).max() < 10.0, np.abs(err).max(axis=0)  # cm
    assert tracker.frames_by_mode["hold"] > 0

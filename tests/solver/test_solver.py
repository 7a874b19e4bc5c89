"""The body solver on in-memory sensor packets from the virtual-sensor simulator.

Truth = the motion the simulator encoded (frame i = packet sequence i).
Accuracy is measured over the take itself (after the T-pose and the
transition), on the 21 body segments; end effectors (head top, hands,
toes) relative to the hip.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _motions import flail_take, hop_flights, hop_take, sit_take

from axisbridge.data import demo_path
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.fk import forward_kinematics, positions_from_globals
from axisbridge.kinematics.rotations import (
    quat_angle,
    quat_conj,
    quat_from_axis_angle,
    quat_mul,
    quat_rotate,
    twist_about_y,
    twist_angle,
    yaw_quat,
)
from axisbridge.model.presets import SENSORED_BONES, axis_neuron_skeleton
from axisbridge.protocols.sensor_packet import SEGMENT_MODULES, SensorPacket, SensorRecord
from axisbridge.solver.accuracy import hip_drift, pose_errors
from axisbridge.solver.body import BodySolver, SegmentPlan
from axisbridge.solver.pose_axes import facing_from_pose_rotations
from axisbridge.solver.poses import PoseSequence
from axisbridge.take import Take
from axisbridge_simulator.gait import WalkParameters, walk_take
from axisbridge_simulator.sensors import NoiseModel, SensorSimulation

SHORT_HOLDS: dict[str, float] = {"tpose_seconds": 2.5, "transition_seconds": 0.5, "pose_seconds": 1.5}
"""A calibration sequence held just long enough (s): the solver calibrates on 2 s of still T-pose and takes a pose
from 1 s of stillness."""


@pytest.fixture(scope="module")
def demo() -> Take:
    return read_bvh(demo_path())


def _run(sim: SensorSimulation, solver: BodySolver) -> dict[int, object]:
    return {pose.sequence: pose for p in sim.packets() if (pose := solver.solve(p)) is not None}


def _solve(sim: SensorSimulation, count: int) -> tuple[BodySolver, np.ndarray | None]:
    """A solver fed the first ``count`` packets, and its mountings right after the T-pose (None if not reached)."""
    solver = BodySolver(sim.truth.skeleton)
    at_tpose = None
    for p in sim.packets(count=count):
        solver.solve(p)
        if p.sequence == sim.tpose_frames - 1:
            at_tpose = solver.calibration.mounting.copy()
    return solver, at_tpose


def _module_heading_errors(sim: SensorSimulation, solver: BodySolver, sequence: int) -> np.ndarray:
    """(modules,) deg: how far each module's solved heading (calibration's left times the fused orientation) is from
    the true module's at packet ``sequence`` (modulo the cycle of a looping simulation)."""
    sk = sim.truth.skeleton
    true_segments = forward_kinematics(sk, sim.truth.motion[sequence % sim.n_frames][None])[1][0, [sk.index(b) for b in SENSORED_BONES]]
    off = quat_mul(quat_mul(solver.calibration.left, solver.fusion.quats()), quat_conj(quat_mul(true_segments, sim.mounting)))
    return np.degrees(np.abs(twist_angle(off)))


def _errors(sim: SensorSimulation, poses: dict[int, object]) -> tuple[np.ndarray, np.ndarray]:
    """(frames, 21) orientation errors in degrees and (frames, 5) end-effector errors in cm, over the take."""
    frames = np.arange(sim.take_start, sim.n_frames)
    g = np.stack([poses[i].globals for i in frames])  # type: ignore[attr-defined]
    p = np.stack([poses[i].positions for i in frames])  # type: ignore[attr-defined]
    return pose_errors(sim.truth.skeleton, sim.truth.motion, frames, g, p)


def test_calibration_recovers_a_known_tilt_mounting_on_noise_free_data(demo: Take) -> None:
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(17, 3))
    axes[:, 1] = 0.0  # tilts only: the part a static T-pose can observe without a magnetometer
    mounting = quat_from_axis_angle(axes, np.radians(rng.uniform(5, 15, size=17)))
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=1, mounting=mounting)
    solver, _ = _solve(sim, sim.tpose_frames)
    assert solver.calibrated
    err = np.degrees(quat_angle(solver.calibration.mounting, mounting))
    assert err.max() < 1.0, err


@pytest.fixture(scope="module")
def misaligned_6d(demo: Take) -> tuple[SensorSimulation, BodySolver, np.ndarray]:
    """6D modules strapped on up to 15 deg off, nothing else off: the simulation, its solver fed the whole calibration
    sequence and its mountings right after the T-pose."""
    sim = SensorSimulation(demo.slice(0, 10), noise=NoiseModel(misalignment_deg=15.0), seed=3, magnetometer=False, **SHORT_HOLDS)
    solver, at_tpose = _solve(sim, sim.take_start)
    assert at_tpose is not None
    return sim, solver, at_tpose


def test_calibration_recovers_the_tilt_of_any_mounting_in_6d(misaligned_6d: tuple[SensorSimulation, BodySolver, np.ndarray]) -> None:
    sim, _solver, est = misaligned_6d
    # the module's up axis in bone axes (the gravity direction at the T-pose) is recovered exactly;
    # its twist about the bone's vertical is not observable and is set to zero (docs/solver.md)
    up = np.array([0.0, 1.0, 0.0])
    true_up = quat_rotate(quat_conj(sim.mounting), up)
    est_up = quat_rotate(quat_conj(est), up)
    angle = np.degrees(np.arccos(np.clip(np.sum(true_up * est_up, axis=-1), -1, 1)))
    assert angle.max() < 1.0, angle
    assert np.allclose(np.abs(twist_about_y(est)[:, 0]), 1.0, atol=1e-9)


def test_calibration_recovers_the_whole_mounting_in_9d(demo: Take) -> None:
    # with the magnetometer every module's heading is in one earth frame: its yaw on the segment is observed too
    sim = SensorSimulation(demo.slice(0, 10), noise=NoiseModel(misalignment_deg=15.0), seed=3)
    solver, _ = _solve(sim, sim.tpose_frames)
    assert solver.calibration.nine_d.all()
    rel = quat_mul(solver.calibration.mounting, quat_conj(sim.mounting))  # = one common heading error
    spread = np.degrees(quat_angle(rel, rel[:1]))
    assert spread.max() < 1.0, spread
    assert np.degrees(quat_angle(rel[0], np.array([1.0, 0, 0, 0]))) < 3.0
    yaw_6d = np.degrees(quat_angle(twist_about_y(sim.mounting), np.array([1.0, 0, 0, 0])))
    assert yaw_6d.max() > 5.0  # the yaws really differ: a 6D calibration would miss them


def test_the_pose_axes_fix_the_facing_that_the_mountings_yaw_biases_in_9d(demo: Take) -> None:
    # every module strapped on turned 8 deg the same way about the vertical (plus a random tilt): the T-pose alone
    # cannot tell that from the subject facing 8 deg off; the segments' rotation axes into the S / A / L poses can
    rng = np.random.default_rng(11)
    tilt_axes = rng.normal(size=(17, 3))
    tilt_axes[:, 1] = 0.0
    tilt = quat_from_axis_angle(tilt_axes, np.radians(rng.uniform(0, 10, size=17)))
    mounting = quat_mul(yaw_quat(np.radians(8.0)), tilt)
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=2, mounting=mounting, **SHORT_HOLDS)
    solver, at_tpose = _solve(sim, sim.take_start)
    assert at_tpose is not None
    rel = quat_mul(at_tpose, quat_conj(mounting))
    assert np.degrees(quat_angle(rel, np.array([1.0, 0, 0, 0]))).min() > 7.0  # the modules' mean: 8 deg off
    assert solver.counters["calibration_poses"] == 4
    assert solver.calibration.facing_from_poses >= 10
    rel = quat_mul(solver.calibration.mounting, quat_conj(mounting))
    err = np.degrees(quat_angle(rel, np.array([1.0, 0, 0, 0])))
    assert err.max() < 0.3, err


@pytest.mark.parametrize("shoulders_ride_on_the_back", [True, False])
def test_the_pose_axes_give_each_6d_module_its_yaw_on_the_segment(
    demo: Take, shoulders_ride_on_the_back: bool, monkeypatch: pytest.MonkeyPatch, request: pytest.FixtureRequest
) -> None:
    if shoulders_ride_on_the_back:
        sim, solver, at_tpose = request.getfixturevalue("misaligned_6d")
    else:
        monkeypatch.setattr("axisbridge.solver.body.RIDES_ON", {})
        sim = SensorSimulation(demo.slice(0, 10), noise=NoiseModel(misalignment_deg=15.0), seed=3, magnetometer=False, **SHORT_HOLDS)
        solver, at_tpose = _solve(sim, sim.take_start)
        assert at_tpose is not None
    before = np.degrees(quat_angle(at_tpose, sim.mounting))
    cal = solver.calibration
    after = np.degrees(quat_angle(cal.mounting, sim.mounting))
    turned = cal.mount_yaw_from_poses
    assert turned.all()
    assert before.max() > 5.0  # a yaw the T-pose could not see
    # each segment turns about one body axis in each pose, but the shoulders shrug (5 deg about their forward axis) in
    # the S pose while the trunk bends 35 deg: their own axis there is 8 deg off the lateral one. Read against the
    # back's forward axis in the side lean, where they ride on it, their yaw is exact too; from their own axes, 4 deg off
    shoulders = np.isin(SENSORED_BONES, ("LeftShoulder", "RightShoulder"))
    assert after[~shoulders].max() < 0.05, after
    if shoulders_ride_on_the_back:
        assert after[shoulders].max() < 0.05, after
    else:
        assert 2.0 < after[shoulders].max() < 4.5, after


@pytest.fixture(scope="module")
def floor_field(demo: Take) -> dict[str, object]:
    """A looping simulation with the floor's field disturbance (4 uT at the floor, nothing else off but the mountings)
    and the T, S, L sequence, solved for two cycles with :meth:`BodySolver.recalibrate` called 30 packets before the
    end of the first: what the solver says at packets of interest of both passes."""
    sim = SensorSimulation(
        demo.slice(0, 10),
        noise=NoiseModel(misalignment_deg=15.0, mag_disturbance_ut=4.0),
        seed=2,
        loop=True,
        calibration_poses=("T", "S", "L"),
        **SHORT_HOLDS,
    )
    cycle = sim.n_frames
    solver = BodySolver(sim.truth.skeleton)
    legs = solver.calibration.floor_modules
    out: dict[str, object] = {"sim": sim, "legs": legs}
    for p in sim.packets(count=2 * cycle):
        solver.solve(p)
        if p.sequence == sim.take_start - 1:
            cal = solver.calibration
            out["first"] = dict(
                floor_modules=cal.floor_modules.copy(),
                nine_d=cal.nine_d.copy(),
                mount_yaw_from_poses=cal.mount_yaw_from_poses.copy(),
                legs_heading_from_poses=solver.stats()["legs_heading_from_poses"],
                heading_turn=cal.heading_turn.copy(),
                mounting=cal.mounting.copy(),
                heading_errors=_module_heading_errors(sim, solver, p.sequence),
            )
        if p.sequence in (cycle - 30, cycle + sim.tpose_frames - 1, cycle + sim.take_start - 1):
            out[p.sequence] = (
                solver.counters["calibrations"],
                solver.stats()["legs_heading_from_poses"],
                _module_heading_errors(sim, solver, p.sequence)[legs].max(),
            )
        if p.sequence == cycle - 30:
            solver.recalibrate()
    return out


def test_the_legs_heading_comes_from_the_poses_not_from_the_floor_field_in_9d(floor_field: dict) -> None:
    # the floor's field turns the leg modules' magnetic heading at the calibration spot by degrees (the feet most); a
    # 9D calibration that kept it would start the take with the legs that far off and then watch VQF turn them away as
    # the field averages out
    sim, cal = floor_field["sim"], floor_field["first"]
    legs = cal["floor_modules"]
    assert list(np.asarray(SENSORED_BONES)[legs]) == ["RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot"]
    assert cal["nine_d"].all() and cal["mount_yaw_from_poses"][legs].all() and cal["legs_heading_from_poses"] == 6
    turn = np.degrees(np.abs(cal["heading_turn"]))
    assert turn[legs].max() > 5.0 and np.all(turn[~legs] == 0.0), turn
    heading_err = cal["heading_errors"]  # deg, at the end of the calibration sequence
    assert heading_err[legs].max() < 1.0, heading_err
    assert np.degrees(quat_angle(cal["mounting"][legs], sim.mounting[legs])).max() < 0.5


def test_a_recalibration_gives_the_legs_their_heading_from_its_own_poses(floor_field: dict) -> None:
    # the looping simulator offers the sequence again; recalibrate() during the first pass's take: its T-pose alone
    # keeps the magnetometer's yaw for the legs, its poses give them the poses' yaw and heading again
    sim = floor_field["sim"]
    cycle = sim.n_frames
    assert floor_field[cycle - 30][:2] == (1, 6)
    assert floor_field[cycle + sim.tpose_frames - 1][:2] == (2, 0)  # the new T-pose: the magnetometer's yaw until the poses
    count, turned, err = floor_field[cycle + sim.take_start - 1]
    assert (count, turned) == (2, 6) and err < 1.0, err  # deg


@pytest.fixture(scope="module")
def realistic(demo: Take) -> tuple[SensorSimulation, BodySolver]:
    """Realistic noise (profile ``realistic``) and the whole T, A, S, L, Q sequence: the simulation and its solver fed
    the sequence."""
    sim = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=0)
    return sim, _solve(sim, sim.take_start)[0]


def _floor_yaw_errors(sim: SensorSimulation, solver: BodySolver) -> np.ndarray:
    """(6,) deg: how far the calibration's mounting of each leg module is turned about the vertical from the true one."""
    cal = solver.calibration
    assert cal.mount_yaw_from_poses[cal.floor_modules].all()
    return np.degrees(np.abs(twist_angle(quat_mul(cal.mounting, quat_conj(sim.mounting)))))[cal.floor_modules]


def test_gravity_keeps_the_gyro_bias_out_of_the_legs_yaw_from_the_poses(
    demo: Take, realistic: tuple[SensorSimulation, BodySolver], monkeypatch: pytest.MonkeyPatch
) -> None:
    # the gyroscope's rotation into each pose, integrated for seconds with a bias 0.01-0.02 deg/s off, tilts the axis of
    # the 12 deg side lean by up to a degree; turned so that the pose's gravity matches the T-pose's, it does not
    corrected = _floor_yaw_errors(*realistic)  # the rotations turned onto the T-pose's last GRAVITY_REF_SECONDS of gravity
    own = PoseSequence.pose_rotations
    monkeypatch.setattr(PoseSequence, "pose_rotations", lambda self, bias=None: own(self, bias, None))
    sim = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=0)  # the fixture's packets again
    gyro_only = _floor_yaw_errors(sim, _solve(sim, sim.take_start)[0])
    assert corrected.max() < 0.25 and gyro_only.max() > 0.4, (corrected, gyro_only)  # deg


@pytest.fixture(scope="module")
def sloppy_sequence(demo: Take) -> tuple[SensorSimulation, BodySolver]:
    """The A, S, L poses taken up to 5 deg off at every joint (profile ``realistic-sloppy``): the simulation and its
    solver fed the T, A, S, L sequence."""
    sim = SensorSimulation(demo.slice(0, 10), noise="realistic-sloppy", seed=1, calibration_poses=("T", "A", "S", "L"), **SHORT_HOLDS)
    return sim, _solve(sim, sim.take_start)[0]


@pytest.mark.parametrize(
    "noise, poses",
    [("realistic-sloppy", ("T", "A", "S", "L")), ("realistic", ("T", "A", "S")), ("realistic", ("T", "A", "S", "A", "S"))],
    ids=["loose-poses", "no-side-lean", "squat-twice"],
)
def test_the_legs_keep_their_magnetic_yaw_when_the_poses_cannot_be_trusted(
    demo: Take, noise: str, poses: tuple[str, ...], request: pytest.FixtureRequest
) -> None:
    # poses taken up to 5 deg off at every joint give the legs' yaw worse than the magnetometer does (their own two
    # axes disagree by more than AXIS_SD_TRUST_DEG); without the side lean no leg turns about a second axis to tell,
    # and a squat taken twice gives two readings of one axis, which agree whatever its error
    from axisbridge.solver.calibration import AXIS_SD_TRUST_DEG

    if noise == "realistic-sloppy":
        sim, solver = request.getfixturevalue("sloppy_sequence")
        assert sim.calibration_poses == poses
    else:
        sim = SensorSimulation(demo.slice(0, 10), noise=noise, seed=1, calibration_poses=poses, **SHORT_HOLDS)
        solver = _solve(sim, sim.take_start)[0]
    cal = solver.calibration
    assert cal.nine_d.all() and not cal.heading_turn.any() and solver.stats()["legs_heading_from_poses"] == 0
    if "L" in poses:
        assert cal.floor_axis_sd is not None and np.degrees(cal.floor_axis_sd) > AXIS_SD_TRUST_DEG
    else:
        assert cal.floor_axis_sd is None


def test_the_fusion_turns_a_magnetic_heading_from_the_calibration_instant() -> None:
    from axisbridge.solver.fusion import ModuleFusion

    # two still flat modules in one field: the turn applies to the heading at the calibration instant of the replay
    fusion = ModuleFusion(2, 1 / 120, use_mag=True)
    n = 4 * 120
    gyro = np.zeros((n, 2, 3))
    accel = np.tile([0.0, 0.0, -1.0], (n, 2, 1))
    mag = np.tile([20.0, 0.0, -40.0], (n, 2, 1))
    mag[n // 2 :, 0] = [20.0 * np.cos(np.radians(30.0)), 20.0 * np.sin(np.radians(30.0)), -40.0]  # after the instant: a turned field
    mag[:, 1] = np.nan  # module 1 has no magnetometer: 6D
    at_calibration = fusion.replay(gyro, accel, mag, n // 2)
    end = fusion.quats()
    assert np.degrees(quat_angle(end[0], at_calibration[0])) > 1.0  # VQF began to follow the turned field
    fusion.turn_heading(np.array([np.radians(10.0), 0.0]))
    after = fusion.quats()
    assert np.degrees(quat_angle(after[0], at_calibration[0])) == pytest.approx(10.0, abs=0.01)  # from the instant
    assert np.allclose(after[1], end[1])
    turn = quat_mul(after[0], quat_conj(at_calibration[0]))
    turn *= np.sign(turn[0])
    assert turn[2] > 0 and turn[2] == pytest.approx(np.linalg.norm(turn[1:]))  # +10 deg about BVH Y, the vertical
    fusion.turn_heading(np.array([np.radians(10.0), 0.0]))  # from the calibration instant again, not on top
    assert np.allclose(fusion.quats(), after)
    with pytest.raises(ValueError, match="module 1: no magnetic heading"):
        fusion.turn_heading(np.array([0.0, 0.1]))
    with pytest.raises(ValueError, match="finite"):
        fusion.turn_heading(np.array([np.nan, 0.0]))
    assert np.allclose(fusion.quats(), after)  # a refused turn changes nothing
    fusion.update(gyro[0], accel[0], mag[-1])
    with pytest.raises(ValueError, match="right after a replay"):
        fusion.turn_heading(np.array([0.1, 0.0]))


def test_the_field_at_the_calibration_is_the_reference_a_disturbance_is_rejected_against() -> None:
    from axisbridge.solver.fusion import ModuleFusion

    # two still flat modules in one field (20 uT north, 40 uT down, +Z: the LED face is up); 0 is given the field at the calibration as its
    # reference, 1 is left to VQF, which takes a first reference only from 5 s of turning faster than 20 deg/s
    n = 3 * 120
    gyro, accel = np.zeros((n, 2, 3)), np.tile([0.0, 0.0, -1.0], (n, 2, 1))
    room = np.array([20.0, 0.0, 40.0])
    fusion = ModuleFusion(2, 1 / 120, use_mag=True)
    for k in range(n):
        fusion.update(gyro[k], accel[k], np.tile(room, (2, 1)))
    assert list(fusion.field_disturbed()) == [True, True]  # VQF on its own: no reference yet
    fusion.accept_field()
    assert list(fusion.field_disturbed()) == [False, False]
    replayed = ModuleFusion(2, 1 / 120, use_mag=True)
    replayed.replay(gyro, accel, np.tile(room, (n, 2, 1)), n // 2)  # a replay takes it at its calibration instant
    assert list(replayed.field_disturbed()) == [False, False]
    state = fusion._filters[0].state
    assert state["magRefNorm"] == pytest.approx(np.linalg.norm(room), rel=1e-3)
    assert np.degrees(state["magRefDip"]) == pytest.approx(np.degrees(np.arctan2(40.0, 20.0)), abs=0.1)

    # the same again with only module 0 accepted, then 10 s beside a steel cabinet: 30 uT more, sideways (20 % on the norm)
    fusion = ModuleFusion(2, 1 / 120, use_mag=True)
    fusion.replay(gyro, accel, np.tile(room, (n, 2, 1)), n)
    fusion.accept_field()
    state = fusion._filters[1].state
    state.update(magRefNorm=0.0, magRefDip=0.0, magDistDetected=True, magRejectT=60.0)  # VQF's start-up state
    fusion._filters[1].state = state
    before = fusion.quats()
    cabinet = np.tile(room + [0.0, 30.0, 0.0], (2, 1))
    for _ in range(10 * 120):
        during = fusion.update(gyro[0], accel[0], cabinet)
    assert list(fusion.field_disturbed()) == [True, True]
    turned = np.degrees(quat_angle(during, before))
    assert turned[0] < 1.0 and turned[1] > 10.0, turned  # rejected against the reference (but for the few samples VQF
    # takes to see it); fused at half gain without
    for _ in range(3 * 120):
        fusion.update(gyro[0], accel[0], np.tile(room, (2, 1)))
    assert not fusion.field_disturbed()[0]  # back in the room's field: fused again
    with_no_mag = ModuleFusion(2, 1 / 120, use_mag=True)
    with_no_mag.accept_field()  # nothing fused yet: nothing to accept, and no module is disturbed
    assert not with_no_mag.field_disturbed().any()


def test_no_module_counts_as_magnetically_disturbed_before_the_calibration(demo: Take) -> None:
    # before the calibration the fusion has no reference field to tell a disturbance against
    sim = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=1, calibration_poses=("T",), **SHORT_HOLDS)
    solver = BodySolver(sim.truth.skeleton)
    states: list[tuple[str, int]] = []
    for p in sim.packets():
        solver.solve(p)
        states.append((solver.state, solver.stats()["mag_disturbed"]))
    assert {d for state, d in states if state != "tracking"} == {0}
    assert states[-1][0] == "tracking" and states[-1][1] == 0  # an undisturbed room once calibrated too


def test_the_solver_rejects_a_field_disturbance_during_the_take(demo: Take) -> None:
    # the demo with a magnet passing the whole body for 2 s (every module's field 1.5 times stronger and 15 uT more
    # along its own X: at least 10 uT, 20 %, off the room's norm, which VQF calls a disturbance): the solved
    # orientations stay where they are without it, and the status counts the disturbed modules (a leg only once it
    # fuses a sample: near its calibration attitude)
    sim = SensorSimulation(demo.slice(0, 480), noise="realistic", seed=1, calibration_poses=("T",), **SHORT_HOLDS)
    start = sim.take_start + 60
    clean, disturbed = BodySolver(sim.truth.skeleton), BodySolver(sim.truth.skeleton)
    worst, seen = 0.0, 0
    for p in sim.packets():
        a = clean.solve(p)
        if start <= p.sequence < start + 240:
            p = SensorPacket(
                p.version,
                p.hub_id,
                p.sequence,
                p.timestamp_us,
                [SensorRecord(r.module_id, r.accel, r.gyro, 1.5 * r.mag + [15.0, 0.0, 0.0], r.quat) for r in p.records],
            )
        b = disturbed.solve(p)
        if p.sequence == sim.take_start:
            assert clean.stats()["mag_disturbed"] == 0
        if a is not None and b is not None and p.sequence >= start:
            worst = max(worst, float(np.degrees(quat_angle(a.globals, b.globals)).max()))
            seen = max(seen, disturbed.stats()["mag_disturbed"])
    gated = np.isfinite(disturbed.fusion.mag_gate_deg)  # the legs: they see the room's field again once they fuse it
    assert seen >= 11 and not disturbed.fusion.field_disturbed()[~gated].any(), seen
    assert worst < 0.6, worst  # deg


def test_two_modules_with_a_magnetometer_are_calibrated_as_6d_ones(demo: Take) -> None:
    # one common 9D frame needs 3 modules at least; fewer are each calibrated on their own, yaw from the poses included
    sim = SensorSimulation(demo.slice(0, 10), noise=NoiseModel(misalignment_deg=15.0), seed=3, **SHORT_HOLDS)
    solver = BodySolver(sim.truth.skeleton)
    with_mag = {SEGMENT_MODULES["Hips"], SEGMENT_MODULES["Head"]}
    for p in sim.packets(count=sim.take_start):
        records = [SensorRecord(r.module_id, r.accel, r.gyro, r.mag if r.module_id in with_mag else None) for r in p.records]
        solver.solve(SensorPacket(p.version, p.hub_id, p.sequence, p.timestamp_us, records))
    cal = solver.calibration
    assert not cal.nine_d.any() and cal.facing_from_poses == 0
    assert cal.mount_yaw_from_poses[[SENSORED_BONES.index("Hips"), SENSORED_BONES.index("Head")]].all()


def test_facing_from_pose_rotations_reads_lateral_and_forward_axes() -> None:
    facing = np.radians(30.0)
    n = 6
    rng = np.random.default_rng(4)
    q_t = quat_mul(
        yaw_quat(facing + np.radians(rng.uniform(-6, 6, size=n))), quat_from_axis_angle(rng.normal(size=(n, 3)), np.full(n, 0.1))
    )
    lateral = quat_rotate(yaw_quat(facing), np.array([1.0, 0.0, 0.0]))
    forward = quat_rotate(yaw_quat(facing), np.array([0.0, 0.0, 1.0]))
    up = np.array([0.0, 1.0, 0.0])

    def about(world_axes: np.ndarray, deg: np.ndarray) -> np.ndarray:  # world axis -> rotation in module axes
        return quat_from_axis_angle(quat_rotate(quat_conj(q_t), world_axes), np.radians(deg))

    squat = about(np.tile(lateral, (n, 1)), np.array([25.0, -50, 40, 25, -50, 40]))
    lean = about(np.tile(-forward, (n, 1)), np.array([12.0, 12, 12, 5, 5, 5]))  # the last three below 10 deg: skipped
    turn = about(np.tile(up, (n, 1)), np.full(n, 30.0))  # about the vertical: skipped
    est, used, standard_error = facing_from_pose_rotations(q_t, [squat, lean, turn], np.radians(24.0))  # type: ignore[misc]
    assert used == 9
    assert abs(np.degrees(est - facing)) < 1e-6
    assert standard_error < 1e-9  # every axis agrees
    few = about(np.tile(forward, (n, 1)), np.array([12.0, 12, 5, 5, 5, 5]))  # two usable axes
    assert facing_from_pose_rotations(q_t, [turn, few], np.radians(24.0), min_axes=3) is None
    assert facing_from_pose_rotations(q_t, [squat], np.radians(50.0)) is None  # every axis outside the window


def test_calibration_poses_estimate_the_accelerometer_bias(realistic: tuple[SensorSimulation, BodySolver]) -> None:
    sim, solver = realistic
    assert solver.counters["calibration_poses"] == len(sim.calibration_poses) - 1 == 4
    err = np.linalg.norm(solver.accel_bias - sim.accel_bias, axis=-1)
    raw = np.linalg.norm(sim.accel_bias, axis=-1)
    # every module turns about two axes or more over T, A, S, L, Q, so its whole bias is observed
    assert err.max() < 8e-3, err  # g
    assert np.median(err) < 0.1 * np.median(raw), (err, raw)


def test_without_the_quarter_turn_the_feet_keep_their_bias_along_the_lateral_axis(
    demo: Take, realistic: tuple[SensorSimulation, BodySolver]
) -> None:
    # in T, A, S, L the feet turn about their lateral axis alone (the squat's heels up): the bias along it is not
    # observed and stays at the estimate's prior, 0, where it tilts the foot as it rolls; the quarter turn observes it
    feet = [SENSORED_BONES.index(b) for b in ("LeftFoot", "RightFoot")]
    along = {}
    tasl = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=0, calibration_poses=("T", "A", "S", "L"))
    for sim, solver in ((tasl, _solve(tasl, tasl.take_start)[0]), realistic):
        lateral = quat_rotate(quat_conj(sim.mounting[feet]), np.array([1.0, 0.0, 0.0]))  # the bone's X in module axes
        along[len(sim.calibration_poses)] = (
            np.einsum("ij,ij->i", solver.accel_bias[feet], lateral),
            np.einsum("ij,ij->i", sim.accel_bias[feet], lateral),
        )
    estimate, true = along[4]  # g
    assert np.all(np.abs(true) > 0.02), true
    assert np.all(np.abs(estimate) < 3e-3), estimate  # not observed
    estimate, true = along[5]
    assert np.all(np.abs(estimate - true) < 4e-3), (estimate, true)


def test_noise_free_take_is_solved_to_a_fraction_of_a_degree(demo: Take) -> None:
    sim = SensorSimulation(demo.slice(0, 240), noise="none", seed=0, calibration_poses=("T",), **SHORT_HOLDS)
    orient, ee = _errors(sim, _run(sim, BodySolver(sim.truth.skeleton)))
    assert orient.mean() < 1.0 and np.percentile(orient, 95) < 2.0, (orient.mean(), np.percentile(orient, 95))  # deg
    assert ee.mean() < 1.0, ee.mean()  # cm


def _standing(seconds: float) -> Take:
    sk = axis_neuron_skeleton(name="standing")
    motion = np.zeros((int(seconds * 120), sk.n_channels))
    motion[:, :3] = sk.offsets[0]
    for arm, z in (("LeftArm", -80.0), ("RightArm", 80.0)):  # arms down, held still
        motion[:, sk.rotation_columns[sk.index(arm)][2]] = z
    return Take(sk, motion, 1 / 120, "standing")


def test_a_module_that_never_reports_is_named(demo: Take, caplog: pytest.LogCaptureFixture) -> None:
    # nothing is published until every module has reported once; a dead module must not leave the user guessing
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0)
    solver = BodySolver(sim.truth.skeleton)
    hand = SEGMENT_MODULES["LeftHand"]
    for p in sim.packets(count=int(6.5 * 120)):
        assert solver.solve(dataclasses.replace(p, records=[r for r in p.records if r.module_id != hand])) is None
    assert solver.state == "waiting" and solver.stats()["modules_seen"] == 16
    warned = [r.getMessage() for r in caplog.records if "waiting for" in r.getMessage()]
    assert len(warned) == 1 and "waiting for 1 of the 17 modules" in warned[0] and f"{hand} (LeftHand)" in warned[0], warned


def test_a_module_that_falls_silent_is_named_once_and_when_it_is_back(demo: Take, caplog: pytest.LogCaptureFixture) -> None:
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0)
    solver = BodySolver(sim.truth.skeleton)
    hand = SEGMENT_MODULES["LeftHand"]
    for i, p in enumerate(sim.packets(count=600)):
        quiet = 120 <= i < 120 + 180  # 1.5 s without the hand's records
        solver.solve(dataclasses.replace(p, records=[r for r in p.records if not (quiet and r.module_id == hand)]))
    told = [r.getMessage() for r in caplog.records if f"module {hand} (LeftHand)" in r.getMessage()]
    assert len(told) == 2 and "has sent nothing for 1 s" in told[0] and "reports again" in told[1], told
    assert solver.counters["silent_modules"] == 1 and solver.counters["missing_records"] == 180


def test_hip_does_not_drift_while_standing() -> None:
    sim = SensorSimulation(_standing(5.0), noise="realistic", seed=5, calibration_poses=("T",), **SHORT_HOLDS)
    poses = _run(sim, BodySolver(sim.truth.skeleton))
    hips = np.stack([poses[i].positions[0] for i in range(sim.take_start, sim.n_frames)])
    travel = np.linalg.norm(hips[-1, [0, 2]] - hips[0, [0, 2]])
    assert travel < 1.0, travel  # cm over 5 s standing
    assert np.ptp(hips[:, 1]) < 2.0


def _hip_drift(sim: SensorSimulation, poses: dict[int, object]) -> float:
    """cm per minute of take (:func:`hip_drift`), from the take's first frame to its last."""
    frames = np.arange(sim.take_start, sim.n_frames)
    solved = np.stack([poses[i].positions[0] for i in frames])  # type: ignore[attr-defined]
    return hip_drift(solved, forward_kinematics(sim.truth.skeleton, sim.truth.motion)[0][frames, 0], len(frames) * sim.frame_time)


@pytest.fixture(scope="module")
def laps() -> Take:
    """4 s of a walk round a 2.5 m circle whose feet roll on still points (4.6 m)."""
    return walk_take(4.0, seed=7, params=WalkParameters(radius_cm=250.0))


@pytest.fixture(scope="module")
def straight() -> Take:
    """4 s of walking a straight line (4.6 m)."""
    return walk_take(4.0, seed=7, params=WalkParameters(radius_cm=0.0))


@pytest.mark.parametrize("magnetometer", [True, False], ids=["9d", "6d"])
@pytest.mark.parametrize("walk", ["laps", "straight"])
def test_the_hip_follows_a_walk_whose_feet_do_not_slide(walk: str, magnetometer: bool, request: pytest.FixtureRequest) -> None:
    # noise-free packets, T-pose only: the drift left is the solver's own; a hip that did not follow the stance foot
    # would be about 69 m/min off
    take: Take = request.getfixturevalue(walk)
    sim = SensorSimulation(take, noise="none", seed=0, magnetometer=magnetometer, calibration_poses=("T",), **SHORT_HOLDS)
    drift = _hip_drift(sim, _run(sim, BodySolver(sim.truth.skeleton)))
    assert drift < 15.0, drift  # cm/min


def test_the_pelvis_accelerometer_tells_the_demo_walk_s_still_points(demo: Take) -> None:
    # noise-free, the demo's first 5 s: the captured walk rolls on whichever of heel and toe the capture planted; the
    # pelvis module's acceleration in the stance tracker's prediction tells which one is still (without it the hip
    # drifts about ten times as far)
    sim = SensorSimulation(demo.slice(0, 600), noise="none", seed=0, calibration_poses=("T",), **SHORT_HOLDS)
    assert _hip_drift(sim, _run(sim, BodySolver(sim.truth.skeleton))) < 30.0  # cm/min


def test_a_silent_pelvis_module_does_not_steer_the_hip() -> None:
    # the pelvis module misses 2.5 s of packets mid-walk: its held last reading must not predict the hip's velocity
    sim = SensorSimulation(walk_take(5.0, seed=2), noise="none", seed=0, calibration_poses=("T",), **SHORT_HOLDS)
    hips = SEGMENT_MODULES["Hips"]
    gone = range(sim.take_start + 120, sim.take_start + 420)
    solver = BodySolver(sim.truth.skeleton)
    poses = {}
    for p in sim.packets():
        if p.sequence in gone:
            p = dataclasses.replace(p, records=[r for r in p.records if r.module_id != hips])
        if (pose := solver.solve(p)) is not None:
            poses[pose.sequence] = pose
    frames = np.arange(sim.take_start, sim.n_frames)
    hip = np.stack([poses[i].positions[0] for i in frames])
    true_hip = forward_kinematics(sim.truth.skeleton, sim.truth.motion)[0][frames, 0]
    err = (hip - true_hip)[:, [0, 2]]
    # cm over the 5.7 m walk: the hip's segment holds its last orientation meanwhile, and the held reading as the
    # prediction would add as much again
    assert np.linalg.norm(err[-1] - err[0]) < 8.0, err[-1] - err[0]
    assert solver.counters["missing_records"] == len(gone)


def test_frames_carry_the_sequence_number_and_bridge_lost_packets(demo: Take) -> None:
    sim = SensorSimulation(demo.slice(0, 60), noise="realistic", seed=2, calibration_poses=("T",), **SHORT_HOLDS)
    solver = BodySolver(sim.truth.skeleton, actor="suit")
    frames = []
    for p in sim.packets():
        if p.sequence % 50 == 7 and p.sequence > sim.tpose_frames:
            continue  # lost on the wire
        f = solver.push(p, stamp_ns=123)
        if f is not None:
            frames.append((p, f))
    assert frames and solver.counters["bridged_periods"] > 0
    for p, f in frames:
        assert f.frame == p.sequence and f.t == pytest.approx(p.timestamp_us * 1e-6)
        assert f.actor == "suit" and f.stamp_ns == 123
        assert f.values is not None and f.values.shape == (f.skeleton.n_channels,)
        assert f.calc is not None and f.calc.n_frames == 1
    calc = frames[-1][1].calc
    # A and W are the module's raw readings for sensored bones, zero for the interpolated ones
    p = frames[-1][0]
    rec = p.by_module()[SEGMENT_MODULES["LeftLeg"]]
    k = calc.bone_index("LeftLeg")
    assert np.array_equal(calc.A[0, k], rec.accel) and np.array_equal(calc.W[0, k], rec.gyro)
    assert not np.any(calc.A[0, calc.bone_index("Spine1")])
    assert np.allclose(np.linalg.norm(calc.Q[0], axis=-1), 1.0)


def test_no_frames_before_calibration_and_unknown_modules_are_counted() -> None:
    solver = BodySolver()
    records = [SensorRecord(SEGMENT_MODULES[b], np.array([0.0, 0.0, 1.0]), np.array([0.0, 2.0, 0.0])) for b in SENSORED_BONES]
    records.append(SensorRecord(0xEE, np.zeros(3), np.zeros(3)))
    for i in range(300):  # spinning at 2 rad/s: never still, so never calibrated
        assert solver.push(SensorPacket(1, 1, i, i * 8333, records)) is None
    assert solver.state == "calibrating"
    assert solver.counters["unknown_modules"] == 300


def test_interpolated_segments_follow_the_documented_fractions() -> None:
    sk = axis_neuron_skeleton()
    plan = SegmentPlan.build(sk, SENSORED_BONES)
    frac = {sk.joints[j]: f for j, f in zip(plan.slerp_joints, plan.slerp_frac)}
    assert frac == pytest.approx({"Spine": 0.25, "Spine1": 0.5, "Spine2": 0.75, "Neck": 0.5})
    seg = np.tile([1.0, 0.0, 0.0, 0.0], (17, 1))
    seg[SENSORED_BONES.index("Spine3")] = quat_from_axis_angle(np.array([1.0, 0, 0]), np.radians(40.0))
    g = plan.globals_from_segments(seg, sk.n_joints)
    assert np.degrees(quat_angle(g[sk.index("Spine1")], g[0])) == pytest.approx(20.0)
    assert np.array_equal(g[sk.index("LeftHandIndex2")], g[sk.index("LeftHand")])  # fingers: identity local


def test_positions_from_globals_match_forward_kinematics(demo: Take) -> None:
    pos, quat = forward_kinematics(demo.skeleton, demo.motion[:5])
    for f in range(5):
        p = positions_from_globals(demo.skeleton, quat[f], root=pos[f, 0])
        assert np.allclose(p, pos[f], atol=1e-9)
    assert np.allclose(positions_from_globals(demo.skeleton, quat, root=pos[:, 0]), pos, atol=1e-9)  # all 5 at once


def test_a_skeleton_without_the_sensored_segments_is_refused() -> None:
    from axisbridge.errors import SkeletonMismatchError
    from axisbridge.model.skeleton import Skeleton

    sk = Skeleton(
        ("Hips", "Spine"),
        (-1, 0),
        [[0, 90, 0], [0, 10, 0]],
        [("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"), ("Yrotation", "Xrotation", "Zrotation")],
    )
    with pytest.raises(SkeletonMismatchError, match="sensored segment"):
        BodySolver(sk)


def test_the_same_seed_sends_the_same_packets(demo: Take) -> None:
    a = list(SensorSimulation(demo.slice(0, 20), seed=11).packets())
    b = list(SensorSimulation(demo.slice(0, 20), seed=11).packets())
    c = list(SensorSimulation(demo.slice(0, 20), seed=12).packets())
    assert a == b and a != c


def test_simulated_magnetometer_reads_the_dipping_earth_field(demo: Take) -> None:
    clean = SensorSimulation(demo.slice(0, 10), noise="none", seed=0)
    accel, _gyro, mag = clean.readings_with_mag(0, 10)
    assert mag is not None
    assert np.allclose(np.linalg.norm(mag, axis=-1), 50.0, atol=1e-6)
    cos = np.sum(accel * mag, axis=-1) / (np.linalg.norm(accel, axis=-1) * np.linalg.norm(mag, axis=-1))
    assert np.allclose(np.degrees(np.arccos(cos)), 150.0, atol=0.01)  # up vs. a field dipping 60 deg below north
    noisy = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=0)
    _a, _g, m2 = noisy.readings_with_mag(0, 10)
    assert m2 is not None and 0.2 < np.abs(m2 - mag).mean() < 5.0  # hard / soft iron, noise, the floor's disturbance
    six = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=0, magnetometer=False)
    assert all(r.mag is None for r in next(iter(six.packets(count=1))).records)
    # the accel / gyro stream of a seed does not depend on the magnetometer
    a6, g6 = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=0, magnetometer=False).readings(0, 10)
    assert np.array_equal(a6, _a) and np.array_equal(g6, _g)


def test_the_pose_recording_stops_and_frees_its_buffer() -> None:
    # T-pose, then standing still with the arms down for longer than the recording may last (here 3 s):
    # one pose, then recording ends (bounded memory)
    sim = SensorSimulation(_standing(4.0), noise="realistic", seed=8, tpose_seconds=2.5, transition_seconds=0.5, calibration_poses=("T",))
    solver = BodySolver(sim.truth.skeleton)
    solver.sequence = PoseSequence(17, solver.frame_time, solver.calibration.needed, max_seconds=3.0)
    for p in sim.packets():
        solver.solve(p)
    assert solver.counters["calibration_poses"] == 1
    assert not solver.sequence.active and solver.sequence.gyro == []
    assert solver.calibrated


def test_a_swaying_subject_still_calibrates_from_every_pose(demo: Take) -> None:
    sim = SensorSimulation(demo.slice(0, 10), noise="realistic-sway", seed=1, **SHORT_HOLDS)
    _pos, q = forward_kinematics(sim.truth.skeleton, sim.truth.motion[: sim.tpose_frames])
    sway = np.degrees(quat_angle(q[:, 0], np.array([1.0, 0, 0, 0])))
    assert 0.2 < sway.max() < 1.0  # the hips are not perfectly still in the T-pose
    solver, _ = _solve(sim, sim.take_start)
    assert solver.calibrated and solver.counters["calibration_poses"] == 4


def test_realistic_stable_drifts_a_tenth_of_the_realistic_gyro_bias(demo: Take) -> None:
    # one seed draws the same turn-on bias, walk steps and white noise under both profiles; the walk's steps
    # are scaled by 0.01 against 0.001 deg/s per sqrt(s), so the two gyro streams differ by 0.009 of a unit walk
    gyro = {}
    for noise in ("realistic", "realistic-stable"):
        sim = SensorSimulation(demo.slice(0, 10), noise=noise, seed=4)
        gyro[noise] = np.degrees(sim.readings(0, 120 * 13)[1])  # the calibration sequence: 13 s
    apart = gyro["realistic"] - gyro["realistic-stable"]
    assert np.sqrt(np.mean(apart[0] ** 2)) < 1e-3  # the same turn-on bias and noise
    spread = np.sqrt(np.mean(apart[-1] ** 2)) / np.sqrt(13.0)  # deg/s per sqrt(s)
    assert 0.006 < spread < 0.012


def test_realistic_trimmed_draws_a_quarter_of_the_accelerometer_bias(demo: Take) -> None:
    # the same seed draws the same unit normals under both profiles, scaled by 40 mg against 10 mg
    bias = {n: SensorSimulation(demo.slice(0, 10), noise=n, seed=2).accel_bias for n in ("realistic", "realistic-trimmed")}
    assert np.allclose(bias["realistic-trimmed"], bias["realistic"] / 4.0)
    assert 0.005 < np.std(bias["realistic-trimmed"]) < 0.015  # g


def test_a_sloppy_subject_takes_each_pose_a_few_degrees_off(demo: Take, sloppy_sequence: tuple[SensorSimulation, BodySolver]) -> None:
    sloppy, solver = sloppy_sequence
    poses = sloppy.calibration_poses
    exact = SensorSimulation(demo.slice(0, 10), noise="realistic", seed=1, calibration_poses=poses, **SHORT_HOLDS)
    again = SensorSimulation(demo.slice(0, 10), noise="realistic-sloppy", seed=1, calibration_poses=poses, **SHORT_HOLDS)
    sk = exact.truth.skeleton
    holds = [s + int(exact.pose_seconds * exact.rate_hz) // 2 for s in exact.pose_starts[1:]]  # the middle of each held pose
    _p, q_exact = forward_kinematics(sk, exact.truth.motion[holds])
    _p, q_sloppy = forward_kinematics(sk, sloppy.truth.motion[holds])
    body = [sk.index(b) for b in SENSORED_BONES]
    off = np.degrees(quat_angle(q_exact[:, body], q_sloppy[:, body]))
    assert np.all(off.max(axis=1) > 2.0) and off.max() < 5.0 * 8, off.max(axis=1)  # each pose; up to 5 deg a joint, compounded
    assert np.array_equal(sloppy.truth.motion, again.truth.motion)  # from the seed
    _p, q_t = forward_kinematics(sk, sloppy.truth.motion[: sloppy.tpose_frames])
    assert np.allclose(q_t[:, body], forward_kinematics(sk, exact.truth.motion[: exact.tpose_frames])[1][:, body])  # T as defined
    assert solver.calibrated and solver.counters["calibration_poses"] == len(poses) - 1


def test_the_gyro_bias_from_the_tpose_is_not_fooled_by_sway(demo: Take) -> None:
    # a person standing still sways: VQF's estimate at rest takes the sway's rate for bias, the T-pose estimate does not
    from vqf import VQF

    sim = SensorSimulation(demo.slice(0, 10), noise=NoiseModel(gyro_bias_deg_s=0.5, sway_deg=0.5), seed=1)
    accel, gyro = sim.readings(0, sim.take_start)
    seq = PoseSequence(17, sim.frame_time, tpose_samples=240)
    for a, g in zip(accel, gyro):
        if seq.append(g, a, np.full((17, 3), np.nan)) == "tpose_end":
            break
    assert seq.t_run is not None
    err = np.degrees(np.linalg.norm(seq.gyro_bias() - sim.gyro_bias, axis=-1))
    assert err.max() < 0.1, err  # deg/s
    n = seq.t_run[1] + 1
    vqf_err = []
    for k in range(17):
        f = VQF(sim.frame_time)
        f.updateBatch(np.ascontiguousarray(gyro[:n, k]), np.ascontiguousarray(accel[:n, k]) * 9.80665)
        vqf_err.append(np.degrees(np.linalg.norm(f.getBiasEstimate()[0] - sim.gyro_bias[k])))
    assert min(vqf_err) > 0.2, vqf_err  # the sway's rate taken for bias
    assert np.all(err < 0.5 * np.array(vqf_err))


def test_leg_modules_follow_a_magnetic_disturbance_more_slowly() -> None:
    from axisbridge.solver.body import TAU_MAG_BODY, TAU_MAG_LEGS
    from axisbridge.solver.fusion import TAU_MAG, ModuleFusion

    solver = BodySolver()
    legs = [solver.bones.index(b) for b in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")]
    assert np.all(solver.fusion.tau_mag[legs] == TAU_MAG_LEGS)
    assert np.all(np.delete(solver.fusion.tau_mag, legs) == TAU_MAG_BODY) and TAU_MAG_LEGS > TAU_MAG
    # two still modules, flat, in the same field; after 30 s the horizontal field turns by 20 deg (a disturbance)
    fusion = ModuleFusion(2, 1 / 120, use_mag=True, tau_mag=[TAU_MAG, TAU_MAG_LEGS])
    fusion.settle(False)
    gyro, accel = np.zeros((2, 3)), np.tile([0.0, 0.0, -1.0], (2, 1))  # Z down through the LED face: +1 g reads on -Z
    field = lambda deg: np.tile([20.0 * np.cos(np.radians(deg)), 20.0 * np.sin(np.radians(deg)), -40.0], (2, 1))  # noqa: E731
    for _ in range(30 * 120):
        q0 = fusion.update(gyro, accel, field(0.0))
    for _ in range(3 * 120):
        q1 = fusion.update(gyro, accel, field(20.0))
    with pytest.raises(ValueError, match="must be positive"):
        ModuleFusion(2, 1 / 120, tau_mag=[9.0, 0.0])
    with pytest.raises(ValueError, match="one value or 2"):
        ModuleFusion(2, 1 / 120, tau_mag=[9.0, 9.0, 9.0])
    turned = np.degrees(quat_angle(q1, q0))
    assert 2.0 < turned[0] < 10.0 and 0.5 < turned[1] < 0.7 * turned[0], turned


def test_leg_modules_fuse_the_magnetometer_only_near_their_calibration_attitude() -> None:
    from axisbridge.solver.body import MAG_GATE_DEG_LEGS
    from axisbridge.solver.fusion import EARTH_TO_BVH, MAG_GATE_GAP_S, ModuleFusion

    solver = BodySolver()
    legs = [solver.bones.index(b) for b in ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")]
    assert np.all(solver.fusion.mag_gate_deg[legs] == MAG_GATE_DEG_LEGS) and np.all(np.isinf(np.delete(solver.fusion.mag_gate_deg, legs)))
    # three still modules pitched 30 deg in one field: 0 gated and given a flat calibration attitude (30 deg away),
    # 1 not gated, 2 gated and given its own attitude; then the horizontal field turns by 20 deg (about the vertical)
    fusion = ModuleFusion(3, 1 / 120, use_mag=True, mag_gate_deg=[MAG_GATE_DEG_LEGS, np.inf, MAG_GATE_DEG_LEGS])
    fusion.settle(False)
    up = np.array([0.0, np.sin(np.radians(30.0)), -np.cos(np.radians(30.0))])  # module axes (Z down through the LED face)
    gyro, accel = np.zeros((3, 3)), np.tile(up, (3, 1))  # at rest the accelerometer reads +1 g along up
    north = np.cross(up, [1.0, 0.0, 0.0])

    def field(deg: float) -> np.ndarray:  # 20 uT horizontal (turned by deg about the vertical), 40 uT down
        turn = quat_from_axis_angle(up, np.radians(deg))
        return np.tile(20.0 * quat_rotate(turn, north / np.linalg.norm(north)) - 40.0 * up, (3, 1))

    for _ in range(30 * 120):
        q0 = fusion.update(gyro, accel, field(0.0))
    attitude = q0.copy()
    attitude[0] = quat_mul(EARTH_TO_BVH, np.array([0.0, 1.0, 0.0, 0.0]))  # flat: the LED face down, Z toward the earth
    fusion.set_attitude(attitude)
    fused = fusion.mag_fused.copy()
    for _ in range(3 * 120):
        q1 = fusion.update(gyro, accel, field(20.0))
    turned = np.degrees(quat_angle(q1, q0))
    assert turned[0] < 0.01 and turned[1] > 2.0 and turned[2] == pytest.approx(turned[1], abs=1e-9), turned
    assert list(fusion.mag_fused - fused) == [0, 360, 360] and fusion.nine_d.all()
    # kept away from it for MAG_GATE_GAP_S (a subject sitting), module 0 fuses every sample again
    for _ in range(int(MAG_GATE_GAP_S * 120) + 3 * 120):
        q2 = fusion.update(gyro, accel, field(20.0))
    assert np.degrees(quat_angle(q2[0], q0[0])) > 2.0
    with pytest.raises(ValueError, match="must be positive"):
        ModuleFusion(2, 1 / 120, mag_gate_deg=[10.0, 0.0])


# -- the calibration's clock, the subject's facing, the stance label ------------------------------------------------
def test_the_first_pose_comes_after_calibrate_seconds_of_still_t_pose(demo: Take) -> None:
    sim = SensorSimulation(demo.slice(0, 10), noise="none", seed=0)
    solver = BodySolver(sim.truth.skeleton, calibrate_seconds=2.0)
    assert solver.calibration.needed == 240  # 2 s at 120 Hz
    first = next(p.sequence for p in sim.packets(count=sim.tpose_frames) if solver.solve(p) is not None)
    assert 239 <= first <= 245, first  # the 240th still packet of the T-pose (stillness is confirmed within a few)


@pytest.mark.parametrize("magnetometer", [True, False], ids=["9d", "6d"])
def test_the_subject_s_facing_turns_the_solved_body_about_the_vertical(demo: Take, magnetometer: bool) -> None:
    # the simulated subject faces +Z in the T-pose; told it faces 90 deg about +Y, the solver turns the whole body so
    sim = SensorSimulation(demo.slice(0, 60), noise="none", seed=0, magnetometer=magnetometer, calibration_poses=("T",))
    sk = sim.truth.skeleton
    solver = BodySolver(sk, facing_deg=90.0)
    poses = _run(sim, solver)
    frames = np.arange(sim.take_start, sim.n_frames)
    _p, truth_q = forward_kinematics(sk, sim.truth.motion[frames])
    turn = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)
    hips = np.stack([poses[int(i)].globals[0] for i in frames])
    off = np.degrees(quat_angle(hips, quat_mul(np.broadcast_to(turn, truth_q[:, 0].shape), truth_q[:, 0])))
    assert off.max() < 2.0, off.max()


def test_the_stance_label_names_the_pinned_foot() -> None:
    from axisbridge.solver.stance import StanceTracker

    sk = axis_neuron_skeleton()
    tracker = StanceTracker(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    assert tracker.stance == ""
    for pin, side in ((0, "left"), (1, "left"), (2, "right"), (3, "right")):  # left heel, left toe, right heel, right toe
        tracker.pin = pin
        assert tracker.stance == side


def _hip_paths(sim: SensorSimulation, poses: dict[int, object]) -> tuple[np.ndarray, np.ndarray]:
    """(take frames, 3) the solved and the true hip over the take, cm."""
    frames = np.arange(sim.take_start, sim.n_frames)
    solved = np.stack([poses[i].positions[0] for i in frames])  # type: ignore[attr-defined]
    return solved, forward_kinematics(sim.truth.skeleton, sim.truth.motion)[0][frames, 0]


def test_a_hop_flies_the_hip_on_its_ballistic_path() -> None:
    # realistic sensors, two forward hops (0.37 s in the air each): the hip neither freezes in the air nor rides the
    # swinging feet; from take-off to landing it moves as the truth's, within 5 cm, and its path is the truth's length
    take = hop_take(hops=2)
    sim = SensorSimulation(take, noise="realistic", seed=1, **SHORT_HOLDS)
    solved, true = _hip_paths(sim, _run(sim, BodySolver(sim.truth.skeleton)))
    k = sim.take_offset
    assert len(true) == take.n_frames - k  # row i is the take's frame k + i (the run-in plays the frames before k)
    err = solved - true
    for first, last in hop_flights(take):
        assert first - 1 >= k
        d = err[last + 1 - k] - err[first - 1 - k]
        assert np.linalg.norm(d) < 5.0, (first, d)  # cm
    path, true_path = (float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in (solved, true))
    assert abs(path - true_path) < 0.1 * true_path, (path, true_path)


def test_a_seated_subject_swinging_the_legs_stays_put() -> None:
    # realistic sensors, seated on a stool with both feet dangling and swinging: no contact point is still for long;
    # the hip must not ride a swinging foot (it has no way to know the seat's height, only not to run away)
    sim = SensorSimulation(sit_take(seconds=12.0), noise="realistic", seed=2, **SHORT_HOLDS)
    solved, true = _hip_paths(sim, _run(sim, BodySolver(sim.truth.skeleton)))
    err = (solved - true)[:, [0, 2]]
    assert np.linalg.norm(err - err[0], axis=1).max() < 10.0, np.linalg.norm(err - err[0], axis=1).max()  # cm over 12 s
    assert float(np.linalg.norm(np.diff(solved[:, [0, 2]], axis=0), axis=1).sum()) < 50.0  # cm of horizontal path


def test_fast_arm_and_trunk_swings_do_not_tilt_the_sensored_segments() -> None:
    # realistic sensors, standing, the arms swinging at 2 Hz by +-80 deg (the hands at about 1000 deg/s, up to 15 g)
    # and the trunk twisting: the acceleration compensation must not tilt the fused vertical of a turning module
    sim = SensorSimulation(flail_take(seconds=8.0), noise="realistic", seed=0, **SHORT_HOLDS)
    poses = _run(sim, BodySolver(sim.truth.skeleton))
    frames = np.arange(sim.take_start, sim.n_frames)
    sk = sim.truth.skeleton
    idx = [sk.index(b) for b in SENSORED_BONES]
    g = np.stack([poses[i].globals[idx] for i in frames])  # type: ignore[attr-defined]
    true = forward_kinematics(sk, sim.truth.motion)[1][frames][:, idx]
    err = np.degrees(quat_angle(g, true))
    assert err.mean() < 1.0 and np.percentile(err, 95) < 3.0, (err.mean(), np.percentile(err, 95))  # deg


def test_a_straight_walk_after_the_calibration_does_not_freeze_the_hip() -> None:
    # realistic sensors, the full pose sequence, then 20 s of a generated straight walk whose feet roll on still
    # points: once the walk is under way the hip follows the truth's path; a held velocity gone wrong must not hold
    # the hip at every step (it froze: 1.8 m behind after 16 s)
    sim = SensorSimulation(walk_take(20.0, seed=7), noise="realistic", seed=0)
    solved, true = _hip_paths(sim, _run(sim, BodySolver(sim.truth.skeleton)))
    start = int(round(2.0 / sim.frame_time))  # the walk under way
    moved, true_moved = (np.linalg.norm(p[-1, [0, 2]] - p[start, [0, 2]]) for p in (solved, true))
    assert true_moved > 1500.0  # cm: the walk covers ~20 m
    assert abs(moved - true_moved) < 0.02 * true_moved, (moved, true_moved)

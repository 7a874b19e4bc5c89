"""Test takes of motion that is not walking, on the Axis Neuron template, whose truth is known exactly.

* :func:`hop_take`: standing, then forward hops: a crouch, a push-off with both feet flat and still, a flight
  on which the body's centre of mass (adult segment masses, :data:`SEGMENT_MASSES`) follows a
  ballistic path (gravity 981 cm/s^2 down, its take-off velocity held) while the legs swing forward and back and
  tuck (the hip moving against the centre as they do), a landing on both feet flat and still under the hip, and
  a recovery;
* :func:`sit_take`: seated on a high stool, the hip still in the air, both legs dangling and swinging (no point of
  either foot is still or near the floor's height for long);
* :func:`flail_take`: standing on both feet flat and still, the trunk twisting and bending and the arms swinging
  fast (about 1000 deg/s, the hands' acceleration several g);
* :func:`slide_take`: standing, then the whole body slips sideways, the feet with it (no point is still).

Legs: two-bone inverse kinematics from the hip joint to the planned ankle, the knee bending forward. Axes: BVH,
Y up, facing +Z; cm, degrees, seconds; 120 Hz.
"""

from __future__ import annotations

import numpy as np

from axisbridge.kinematics.calc_convert import contact_points
from axisbridge.kinematics.fk import forward_kinematics, global_rotations, motion_from_pose
from axisbridge.kinematics.rotations import matrix_to_quat, quat_from_axis_angle, quat_identity, quat_mul, quat_rotate
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

RATE_HZ = 120.0
G_CM_S2 = 981.0
_X, _Y, _Z = np.eye(3)

SEGMENT_MASSES = (
    # (proximal joint, distal joint ("*": its End Site), share of the body's mass, centre's way from the proximal end)
    # de Leva, J. Biomech. 29(9) 1996, table 4 (adult males), on the Axis Neuron joints nearest to its landmarks
    ("Neck", "Head*", 0.0694, 0.4024),
    ("Hips", "Spine", 0.1117, 0.3885),
    ("Spine", "Spine2", 0.1633, 0.4502),
    ("Spine2", "Neck", 0.1596, 0.7001),
    *(
        row
        for side in ("Left", "Right")
        for row in (
            (f"{side}Arm", f"{side}ForeArm", 0.0271, 0.5772),
            (f"{side}ForeArm", f"{side}Hand", 0.0162, 0.4574),
            (f"{side}Hand", f"{side}HandMiddle1", 0.0061, 0.79),
            (f"{side}UpLeg", f"{side}Leg", 0.1416, 0.4095),
            (f"{side}Leg", f"{side}Foot", 0.0433, 0.4459),
            (f"{side}Foot", f"{side}Foot*", 0.0137, 0.4415),
        )
    ),
)
"""The test body's segments; the shares add up to 1."""


def centre_of_mass(sk: Skeleton, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(frames, 3) the centre of mass (cm) of :data:`SEGMENT_MASSES` for joint positions (frames, joints, 3) and
    global rotations (frames, joints, 4)."""
    out = np.zeros((len(pos), 3))
    for proximal, distal, share, along in SEGMENT_MASSES:
        a = pos[:, sk.index(proximal)]
        j = sk.index(distal.rstrip("*"))
        b = pos[:, j] + quat_rotate(quat[:, j], sk.end_sites[sk.joints[j]]) if distal.endswith("*") else pos[:, j]
        out += share * (a + along * (b - a))
    return out


def _turn(axis: np.ndarray, deg: np.ndarray | float) -> np.ndarray:
    return quat_from_axis_angle(axis, np.radians(deg))


def _smooth(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk ramp 0 -> 1 on [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _hermite(u: np.ndarray, p0: float, v0: float, p1: float, v1: float, span: float) -> np.ndarray:
    """Cubic from (p0, rate v0) at u = 0 to (p1, rate v1) at u = 1; ``span`` s is the time u covers."""
    u2, u3 = u * u, u * u * u
    return (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * span * v0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * span * v1


def _bone(direction: np.ndarray, hinge: np.ndarray, rest_offset: np.ndarray) -> np.ndarray:
    """(n, 4) global rotations turning a bone's rest offset onto ``direction`` (n, 3), its lateral +X onto ``hinge``."""

    def frames(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        y = y / np.linalg.norm(y, axis=-1, keepdims=True)
        x = x - np.sum(x * y, axis=-1, keepdims=True) * y
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
        return np.stack([x, y, np.cross(x, y)], axis=-1)

    return matrix_to_quat(frames(hinge, -direction) @ frames(_X, -np.asarray(rest_offset, dtype=np.float64)).T)


def _pose(sk: Skeleton, pelvis: np.ndarray, local: np.ndarray, ankles: dict[str, np.ndarray]) -> Take:
    """The take with the hip at ``pelvis`` (n, 3), upper-body local rotations ``local`` (n, joints, 4) and each leg
    reaching its ankle target (n, 3) by two-bone IK, the knee forward, the foot flat facing +Z."""
    g = global_rotations(sk, local)
    pelvis_q = g[:, sk.index("Hips")]
    forward = quat_rotate(pelvis_q, _Z)
    for side in ("Left", "Right"):
        thigh, shank, foot = (sk.index(f"{side}{b}") for b in ("UpLeg", "Leg", "Foot"))
        a, b = float(np.linalg.norm(sk.offsets[shank])), float(np.linalg.norm(sk.offsets[foot]))
        hip = pelvis + quat_rotate(pelvis_q, sk.offsets[thigh])
        d = ankles[side] - hip
        dist = np.minimum(np.linalg.norm(d, axis=-1), a + b - 1e-3)
        along = d / np.linalg.norm(d, axis=-1, keepdims=True)
        ahead = forward - np.sum(forward * along, axis=-1, keepdims=True) * along
        ahead /= np.linalg.norm(ahead, axis=-1, keepdims=True)
        cos_hip = np.clip((a * a + dist**2 - b * b) / (2 * a * dist), -1.0, 1.0)
        knee = hip + a * (cos_hip[:, None] * along + np.sqrt(1.0 - cos_hip**2)[:, None] * ahead)
        hinge = np.cross(ahead, along)
        g[:, thigh] = _bone(knee - hip, hinge, sk.offsets[shank])
        g[:, shank] = _bone(hip + dist[:, None] * along - knee, hinge, sk.offsets[foot])
        g[:, foot] = quat_identity((len(pelvis),))
    return Take(sk, motion_from_pose(sk, g, pelvis), 1.0 / RATE_HZ, "motion")


def _arms_down(sk: Skeleton, n: int) -> np.ndarray:
    local = quat_identity((n, sk.n_joints))
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        local[:, sk.index(f"{side}Arm")] = _turn(_Z, 80.0 * sign)
        local[:, sk.index(f"{side}ForeArm")] = _turn(_Y, 20.0 * sign)
    return local


def _standing_geometry(sk: Skeleton, knee_margin_cm: float = 3.0) -> tuple[float, dict[str, np.ndarray]]:
    """The standing hip height (cm, legs ``knee_margin_cm`` short of straight, feet flat on the floor) and each
    ankle's offset from the hip (cm)."""
    _, heel_toe = contact_points(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    ankle_up = -float(heel_toe[1][1])  # the ankle's height above the floor with the foot flat
    offsets, heights = {}, []
    for side in ("Left", "Right"):
        thigh, shank, foot = (sk.index(f"{side}{b}") for b in ("UpLeg", "Leg", "Foot"))
        reach = float(np.linalg.norm(sk.offsets[shank]) + np.linalg.norm(sk.offsets[foot])) - knee_margin_cm
        heights.append(ankle_up + reach - float(sk.offsets[thigh][1]))
        offsets[side] = np.array([float(sk.offsets[thigh][0]), 0.0, 0.0])
    height = min(heights)
    for side in offsets:
        offsets[side][1] = ankle_up - height
    return height, offsets


def hop_take(
    hops: int = 1,
    up_cm_s: float = 180.0,
    forward_cm_s: float = 120.0,
    crouch_cm: float = 18.0,
    stand_s: float = 1.0,
    tuck_cm: float = 15.0,
) -> Take:
    """``hops`` forward hops from standing (see the module docstring): take-off at ``up_cm_s`` up and ``forward_cm_s``
    forward (cm/s), flight ``2 up / g`` s, the feet pulled up to ``tuck_cm`` above their place under the hip in the
    middle of it, landing at the take-off's hip height; ``stand_s`` s standing before, between and after."""
    sk = axis_neuron_skeleton(name="hop")
    height, ankle_off = _standing_geometry(sk)
    flight = 2.0 * up_cm_s / G_CM_S2
    crouch, push, absorb, rise = 0.5, 0.25, 0.3, 0.5
    b = 0.5 * forward_cm_s * push  # the hip's way forward over the push-off (and over the absorption)
    seg: list[tuple[np.ndarray, dict[str, np.ndarray], bool]] = []  # (hip, ankles, in the air)
    z = 0.0  # the hip's forward position where the current hop starts (cm)

    def phase(seconds: float) -> np.ndarray:
        return np.arange(int(round(seconds * RATE_HZ))) / RATE_HZ

    def planted(p: np.ndarray, feet: np.ndarray) -> None:
        seg.append((p, {s: np.broadcast_to(feet + [o[0], height + o[1], 0.0], p.shape) for s, o in ankle_off.items()}, False))

    def stand(seconds: float) -> None:
        p = np.zeros((len(phase(seconds)), 3))
        p[:, 1], p[:, 2] = height, z
        planted(p, np.array([0.0, 0.0, z]))

    stand(stand_s)
    for _ in range(hops):
        feet = np.array([0.0, 0.0, z])
        t = phase(crouch)  # down and back a little
        p = np.zeros((len(t), 3))
        p[:, 1] = height - crouch_cm * _smooth(t / crouch)
        p[:, 2] = z - b * _smooth(t / crouch)
        planted(p, feet)
        t = phase(push)  # extend to the standing height over the feet, leaving it at the take-off velocity
        p = np.zeros((len(t), 3))
        p[:, 1] = _hermite(t / push, height - crouch_cm, 0.0, height, up_cm_s, push)
        p[:, 2] = _hermite(t / push, z - b, 0.0, z, forward_cm_s, push)
        planted(p, feet)
        t = phase(flight)  # ballistic (the hip here; hop_take moves it against the centre of mass below)
        p = np.zeros((len(t), 3))
        p[:, 1] = height + up_cm_s * t - 0.5 * G_CM_S2 * t * t
        p[:, 2] = z + forward_cm_s * t
        u = t / flight
        swing, tuck = b * np.sin(np.pi * u) ** 2, tuck_cm * np.sin(np.pi * u) ** 2  # forward and up, back by the landing
        seg.append(
            (
                p,
                {
                    s: p + o + np.array([0.0, 1.0, 0.0]) * tuck[:, None] + np.array([0.0, 0.0, 1.0]) * swing[:, None]
                    for s, o in ankle_off.items()
                },
                True,
            )
        )
        z = z + forward_cm_s * flight
        feet = np.array([0.0, 0.0, z])
        t = phase(absorb)  # down at the landing velocity, on into a crouch ahead of the feet
        p = np.zeros((len(t), 3))
        p[:, 1] = _hermite(t / absorb, height, -up_cm_s, height - crouch_cm, 0.0, absorb)
        p[:, 2] = _hermite(t / absorb, z, forward_cm_s, z + b, 0.0, absorb)
        planted(p, feet)
        t = phase(rise)  # up and back over the feet
        p = np.zeros((len(t), 3))
        p[:, 1] = height - crouch_cm * (1.0 - _smooth(t / rise))
        p[:, 2] = z + b * (1.0 - _smooth(t / rise))
        planted(p, feet)
        stand(stand_s)
    pelvis = np.concatenate([s[0] for s in seg])
    ankles = {side: np.concatenate([s[1][side] for s in seg]) for side in ankle_off}
    air = np.concatenate([np.full(len(s[0]), s[2]) for s in seg])
    n = len(pelvis)
    local = _arms_down(sk, n)
    lean = 25.0 * (height - pelvis[:, 1]) / crouch_cm  # the trunk leans forward as the hip drops
    local[:, sk.index("Spine")] = _turn(_X, np.clip(np.where(air, 0.0, lean), 0.0, 30.0))
    # in the air the centre of mass, not the hip, is ballistic: move the hip (and the feet with it) against the
    # centre's offset from the hip, from the take-off's on (the legs' pose relative to the hip is unchanged)
    pos, quat = forward_kinematics(sk, _pose(sk, pelvis, local, ankles).motion)
    centre = centre_of_mass(sk, pos, quat) - pos[:, 0]
    edges = np.flatnonzero(np.diff(air.astype(np.int8)))
    for first, end in edges.reshape(-1, 2) + 1:
        shift = centre[first:end] - centre[first]
        pelvis[first:end] -= shift
        for side in ankles:
            ankles[side][first:end] -= shift
    return _pose(sk, pelvis, local, ankles)


def hop_flights(take: Take) -> list[tuple[int, int]]:
    """The (first, last) frame of each flight of a :func:`hop_take`: where every contact point is off the floor."""
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    joints, offsets = contact_points(sk, (sk.index("LeftFoot"), sk.index("RightFoot")))
    points = pos[:, joints] + quat_rotate(quat[:, joints], offsets)
    air = points[..., 1].min(axis=1) > points[0, :, 1].min() + 0.01
    edges = np.flatnonzero(np.diff(air.astype(int)))
    return [(int(edges[i] + 1), int(edges[i + 1])) for i in range(0, len(edges) - 1, 2)]


def sit_take(seconds: float = 20.0, seat_cm: float = 75.0) -> Take:
    """Seated on a high stool, the hip ``seat_cm`` above the floor, still; the thighs forward, the shanks hanging
    and swinging at 0.5-1.1 Hz by 20-50 deg (the feet never still), the arms resting."""
    sk = axis_neuron_skeleton(name="sit")
    n = int(round(seconds * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    local = _arms_down(sk, n)
    local[:, sk.index("Spine")] = _turn(_X, 5.0 * np.sin(2 * np.pi * 0.2 * t))
    for side, f, amp, ph in (("Left", 0.9, 45.0, 0.0), ("Right", 0.55, 30.0, 1.3)):
        local[:, sk.index(f"{side}UpLeg")] = _turn(_X, -85.0)  # thigh forward, horizontal
        knee = 85.0 + amp * np.sin(2 * np.pi * f * t + ph) * (0.5 + 0.5 * np.sin(2 * np.pi * 0.07 * t + ph))
        local[:, sk.index(f"{side}Leg")] = _turn(_X, knee)
    pelvis = np.zeros((n, 3))
    pelvis[:, 1] = seat_cm
    return Take(sk, motion_from_pose(sk, global_rotations(sk, local), pelvis), 1.0 / RATE_HZ, "sit")


def flail_take(seconds: float = 8.0) -> Take:
    """Standing on both feet flat and still; the trunk twists by +-35 deg at 1.4 Hz and bends by up to 25 deg, the
    arms swing by +-80 deg at 2 Hz (the hands about 1000 deg/s, their acceleration several g), the head nods."""
    sk = axis_neuron_skeleton(name="flail")
    height, ankle_off = _standing_geometry(sk, knee_margin_cm=6.0)
    n = int(round(seconds * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    ramp = _smooth(t / 1.0)  # from standing still into the full swing over the first second
    local = _arms_down(sk, n)
    twist = 35.0 * ramp * np.sin(2 * np.pi * 1.4 * t)
    bend = 12.5 * ramp * (1.0 - np.cos(2 * np.pi * 0.6 * t))
    local[:, sk.index("Spine")] = quat_mul(_turn(_Y, 0.5 * twist), _turn(_X, 0.5 * bend))
    local[:, sk.index("Spine2")] = quat_mul(_turn(_Y, 0.5 * twist), _turn(_X, 0.5 * bend))
    local[:, sk.index("Neck")] = _turn(_X, 20.0 * ramp * np.sin(2 * np.pi * 1.1 * t))
    for side, sign, ph in (("Left", -1.0, 0.0), ("Right", 1.0, np.pi / 2)):
        swing = 80.0 * ramp * np.sin(2 * np.pi * 2.0 * t + ph)
        local[:, sk.index(f"{side}Arm")] = quat_mul(_turn(_X, swing), _turn(_Z, 60.0 * sign))
        local[:, sk.index(f"{side}ForeArm")] = _turn(_Y, sign * (40.0 + 30.0 * ramp * np.sin(2 * np.pi * 2.0 * t + ph + 1.0)))
        local[:, sk.index(f"{side}Hand")] = _turn(_Z, 30.0 * ramp * np.sin(2 * np.pi * 2.6 * t + ph))
    pelvis = np.zeros((n, 3))
    pelvis[:, 1] = height - 4.0 * ramp * (1.0 - np.cos(2 * np.pi * 1.4 * t))  # bobbing on the knees
    ankles = {s: np.broadcast_to([o[0], height + o[1], 0.0], (n, 3)).copy() for s, o in ankle_off.items()}
    return _pose(sk, pelvis, local, ankles)


def slide_take(slide_cm: float = 30.0, slide_s: float = 0.3, stand_s: float = 1.0) -> Take:
    """Standing on both feet flat; then the whole body slides ``slide_cm`` sideways (+X) in ``slide_s`` s on a
    minimum-jerk path, the feet with it (a slip on ice, a shove on a slippery floor: no point is still meanwhile);
    then standing again. ``stand_s`` s before and after."""
    sk = axis_neuron_skeleton(name="slide")
    height, ankle_off = _standing_geometry(sk)
    n_stand, n_slide = int(round(stand_s * RATE_HZ)), int(round(slide_s * RATE_HZ))
    shift = np.concatenate([np.zeros(n_stand), slide_cm * _smooth(np.arange(n_slide) / n_slide), np.full(n_stand, slide_cm)])
    n = len(shift)
    pelvis = np.zeros((n, 3))
    pelvis[:, 0], pelvis[:, 1] = shift, height
    ankles = {s: np.stack([shift + o[0], np.full(n, height + o[1]), np.zeros(n)], axis=1) for s, o in ankle_off.items()}
    return _pose(sk, pelvis, _arms_down(sk, n), ankles)

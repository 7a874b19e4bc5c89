"""Presets: the Axis Neuron 59-joint template and the calc bone orders.

Sources: SPEC.md section 3 (joint order = NeuronDataReader bone index, the
template offsets in cm) and section 4 (calc bone order). Finger offsets are
our own plausible hand; real avatars' offsets come from their BVH header.
"""

from __future__ import annotations

import numpy as np

from axisbridge.model.skeleton import Skeleton

__all__ = [
    "AXIS_JOINTS",
    "AXIS_PARENTS",
    "CALC_BONES_21",
    "CALC_BONES_59",
    "SENSORED_BONES",
    "INTERPOLATED_BONES",
    "axis_neuron_skeleton",
    "calc_bones_for",
]

_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _hand(side: str) -> list[tuple[str, str]]:
    """(joint, parent) pairs of one hand in BVH order."""
    hand = f"{side}Hand"
    out: list[tuple[str, str]] = []
    for finger in _FINGERS:
        parent = hand
        if finger != "Thumb":
            inhand = f"{side}InHand{finger}"
            out.append((inhand, hand))
            parent = inhand
        for k in (1, 2, 3):
            name = f"{side}Hand{finger}{k}"
            out.append((name, parent))
            parent = name
    return out


def _axis_pairs() -> list[tuple[str, str]]:
    pairs = [
        ("Hips", ""),
        ("RightUpLeg", "Hips"),
        ("RightLeg", "RightUpLeg"),
        ("RightFoot", "RightLeg"),
        ("LeftUpLeg", "Hips"),
        ("LeftLeg", "LeftUpLeg"),
        ("LeftFoot", "LeftLeg"),
        ("Spine", "Hips"),
        ("Spine1", "Spine"),
        ("Spine2", "Spine1"),
        ("Spine3", "Spine2"),
        ("Neck", "Spine3"),
        ("Head", "Neck"),
        ("RightShoulder", "Spine3"),
        ("RightArm", "RightShoulder"),
        ("RightForeArm", "RightArm"),
        ("RightHand", "RightForeArm"),
    ]
    pairs += _hand("Right")
    pairs += [("LeftShoulder", "Spine3"), ("LeftArm", "LeftShoulder"), ("LeftForeArm", "LeftArm"), ("LeftHand", "LeftForeArm")]
    pairs += _hand("Left")
    return pairs


_PAIRS = _axis_pairs()
AXIS_JOINTS: tuple[str, ...] = tuple(j for j, _ in _PAIRS)
AXIS_PARENTS: tuple[int, ...] = tuple(AXIS_JOINTS.index(p) if p else -1 for _, p in _PAIRS)
assert len(AXIS_JOINTS) == 59

# Right-side offsets in cm (SPEC section 3); the left side mirrors x.
_BODY_OFFSETS = {
    "Hips": (0.0, 95.729, 0.0),
    "RightUpLeg": (-9.625, -1.639, 0.0),
    "RightLeg": (0.0, -41.481, 0.0),
    "RightFoot": (0.0, -43.120, 0.0),
    "LeftUpLeg": (9.625, -1.639, 0.0),
    "LeftLeg": (0.0, -43.120, 0.0),
    "LeftFoot": (0.0, -43.120, 0.0),
    "Spine": (0.0, 16.395, 0.0),
    "Spine1": (0.0, 10.023, 0.0),
    "Spine2": (0.0, 10.437, 0.0),
    "Spine3": (0.0, 10.023, 0.0),
    "Neck": (0.0, 10.713, 0.0),
    "Head": (0.0, 9.720, 0.0),
    "RightShoulder": (-3.275, 7.142, 0.0),
    "RightArm": (-13.100, 0.0, 0.0),
    "RightForeArm": (-27.250, 0.0, 0.0),
    "RightHand": (-26.750, 0.0, 0.0),
}
# Our plausible right hand (cm): (first segment offset, then 2nd, 3rd, end site length).
_RIGHT_FINGER = {
    "Thumb": [(-2.6, -0.6, 2.9), (-3.1, 0.0, 1.1), (-2.6, 0.0, 0.4), (-2.3, 0.0, 0.0)],
    "Index": [(-3.4, 0.0, 2.3), (-5.7, 0.0, 0.3), (-3.6, 0.0, 0.0), (-2.3, 0.0, 0.0), (-2.0, 0.0, 0.0)],
    "Middle": [(-3.6, 0.0, 0.7), (-5.9, 0.0, 0.0), (-3.9, 0.0, 0.0), (-2.5, 0.0, 0.0), (-2.2, 0.0, 0.0)],
    "Ring": [(-3.5, 0.0, -0.8), (-5.3, 0.0, -0.3), (-3.5, 0.0, 0.0), (-2.3, 0.0, 0.0), (-2.0, 0.0, 0.0)],
    "Pinky": [(-3.2, 0.0, -2.0), (-4.8, 0.0, -0.5), (-2.6, 0.0, 0.0), (-1.8, 0.0, 0.0), (-1.7, 0.0, 0.0)],
}


def _template_offsets() -> tuple[list[tuple[float, float, float]], dict[str, tuple[float, float, float]]]:
    offsets: dict[str, tuple[float, float, float]] = dict(_BODY_OFFSETS)
    for name, off in list(_BODY_OFFSETS.items()):
        if name.startswith("Right") and name not in ("RightUpLeg", "RightLeg", "RightFoot"):
            offsets["Left" + name[5:]] = (-off[0], off[1], off[2])
    ends: dict[str, tuple[float, float, float]] = {
        "RightFoot": (0.0, -7.850, 17.850),
        "LeftFoot": (0.0, -7.850, 17.850),
        "Head": (0.0, 16.450, 0.0),
    }
    for side, sx in (("Right", 1.0), ("Left", -1.0)):
        for finger, segs in _RIGHT_FINGER.items():
            names = ([f"{side}InHand{finger}"] if finger != "Thumb" else []) + [f"{side}Hand{finger}{k}" for k in (1, 2, 3)]
            for name, (x, y, z) in zip(names, segs):
                offsets[name] = (sx * x, y, z)
            x, y, z = segs[-1]
            ends[f"{side}Hand{finger}3"] = (sx * x, y, z)
    return [offsets[j] for j in AXIS_JOINTS], ends


def axis_neuron_skeleton(with_displacement: bool = False, rotation_order: str = "YXZ", name: str = "") -> Skeleton:
    """The Axis Neuron 59-joint template (SPEC section 3).

    With ``with_displacement`` every joint has 6 channels (X/Y/Z position, then
    rotations; 354 values a frame), as Axis Neuron writes with displacement on;
    otherwise the root has 6 and the others 3 (180 values).
    """
    offsets, ends = _template_offsets()
    order = rotation_order.upper()
    rot = tuple(f"{a}rotation" for a in order)
    pos = ("Xposition", "Yposition", "Zposition")
    channels = tuple(pos + rot if (i == 0 or with_displacement) else rot for i in range(len(AXIS_JOINTS)))
    end_sites = {k: np.asarray(v, dtype=np.float64) for k, v in ends.items()}
    return Skeleton(AXIS_JOINTS, AXIS_PARENTS, np.asarray(offsets, dtype=np.float64), channels, end_sites, name)


CALC_BONES_21: tuple[str, ...] = (
    "Hips",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightShoulder",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftShoulder",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "Head",
    "Neck",
    "Spine3",
    "Spine2",
    "Spine1",
    "Spine",
)
"""Calc order of the 21 body segments (SPEC section 4)."""

CALC_BONES_59: tuple[str, ...] = CALC_BONES_21 + tuple(j for j in AXIS_JOINTS[17:36]) + tuple(j for j in AXIS_JOINTS[40:59])
"""21 body segments, then the 38 finger joints in BVH order (right 17-35, left 40-58)."""
assert len(CALC_BONES_59) == 59 and len(set(CALC_BONES_59)) == 59

INTERPOLATED_BONES: tuple[str, ...] = ("Spine", "Spine1", "Spine2", "Neck")
"""Our documented default (SPEC section 4): segments without a sensor module."""

SENSORED_BONES: tuple[str, ...] = tuple(b for b in CALC_BONES_21 if b not in INTERPOLATED_BONES)
"""The 17 segments that carry a sensor module."""
assert len(SENSORED_BONES) == 17

LEG_BONES: tuple[str, ...] = tuple(f"{side}{part}" for side in ("Left", "Right") for part in ("UpLeg", "Leg", "Foot"))
"""The thighs, shanks and feet: the six sensored segments nearest the floor."""


def calc_bones_for(skeleton: Skeleton, n_bones: int | None = None) -> tuple[str, ...]:
    """The calc bone order for ``skeleton``.

    An Axis-Neuron-like skeleton (all 21 body names present) uses SPEC section
    4: 21 bones, or 59 when the fingers are present and ``n_bones`` is not 21.
    Any other skeleton has every joint as a bone, in BVH order.
    """
    names = set(skeleton.joints)
    if all(b in names for b in CALC_BONES_21):
        if n_bones == 21:
            return CALC_BONES_21
        if all(b in names for b in CALC_BONES_59):
            return CALC_BONES_59
        return CALC_BONES_21
    return skeleton.joints

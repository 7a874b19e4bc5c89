"""VMC protocol (SPEC section 8): Axis Neuron joints -> Unity ``HumanBodyBones`` local poses.

Mapping (built by name from the skeleton, so any hierarchy that uses the
Axis names works; absent joints are skipped, docs/vmc.md has the table):

* ``Hips`` -> Hips; ``<S>UpLeg``/``<S>Leg``/``<S>Foot`` -> ``<S>UpperLeg``/
  ``<S>LowerLeg``/``<S>Foot`` (``<S>Toes``/``<S>ToeBase`` -> ``<S>Toes`` when a
  skeleton has one; the Axis Neuron template has none); ``<S>Shoulder``,
  ``<S>Arm`` -> ``<S>UpperArm``, ``<S>ForeArm`` -> ``<S>LowerArm``, ``<S>Hand``;
  ``Neck``, ``Head``; ``<S>Hand<F>1/2/3`` -> ``<S><F>Proximal/Intermediate/
  Distal`` with ``Pinky`` -> ``Little``.
* Spine: the chain ``Spine, Spine1, Spine2, ...`` present in the skeleton maps
  its first joint to Spine, its last to UpperChest and the one below that to
  Chest (Axis Neuron: Spine, Spine1 folded, Spine2 -> Chest, Spine3 ->
  UpperChest; Axis Studio: Spine, Spine1 -> Chest, Spine2 -> UpperChest).
  With ``upper_chest=False`` the last spine joint is Chest and all between
  are folded, as Noitom's own Unity plugin does for avatars without an
  UpperChest.
* Folding: a joint with no humanoid bone (``Spine1``, the ``<S>InHand<F>``
  metacarpals, Axis Studio's ``Neck1``, a WithReference virtual root) sends
  nothing; its rotation and offset are composed into every mapped joint below
  it, i.e. each mapped bone's pose is taken relative to its nearest *mapped*
  ancestor: ``R = R_u1 @ ... @ R_uk @ R_j`` and
  ``p = t_u1 + R_u1 (t_u2 + ... (t_j))``. Global orientations of all mapped
  bones are therefore exactly those of the BVH pose.

Axes: BVH is right-handed, X north, Y up, Z east, cm; an Axis T-pose (all
rotations identity) has bone axes X = body's left, Y up, Z = face direction.
Unity is left-handed, X right, Y up, Z forward, metres, and a humanoid (VRM)
in its T-pose faces +Z with identity normalised bone rotations. Both face +Z
with Y up, and they differ only in the side axis (BVH +X is the body's left,
Unity +X the body's right), so the conversion is the mirror ``M = diag(-1,
1, 1)``: positions ``(x, y, z) cm -> (-x, y, z) / 100 m``; rotations
``R -> M R M``, which for a quaternion (an axial vector part) is
``(s, x, y, z) -> Unity (qx, qy, qz, qw) = (x, -y, -z, s)`` -- the same X
mirror the Perception Neuron Unity SDK applies to Axis Neuron BVH data. The
mirror preserves products, so local = inverse(parent) * global holds on both
sides. Derivation and sources: docs/vmc.md.

Root: ``/VMC/Ext/Root/Pos "root"`` carries the hip's displacement from its
rest (T-pose) position, with identity rotation, so the avatar's root stands
under the hip; ``/VMC/Ext/Bone/Pos "Hips"`` carries the hip's rest offset
and its full (global) rotation. Their sum is the hip position, whichever of
the two a receiver applies.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from axisbridge.errors import SkeletonMismatchError
from axisbridge.kinematics.fk import joint_offsets, local_matrices
from axisbridge.kinematics.rotations import matrix_to_quat, quat_mul
from axisbridge.model.skeleton import Skeleton
from axisbridge.protocols.osc import RowEncoder, element, encode_message, message_prefix

__all__ = [
    "VMC_PORT",
    "HUMAN_BODY_BONES",
    "humanoid_names",
    "VmcMapping",
    "VmcEncoder",
    "bvh_to_unity_position",
    "bvh_to_unity_quat",
]

_INT = struct.Struct(">i")
_FLOAT = struct.Struct(">f")
_SEVEN = struct.Struct(">7f")

VMC_PORT = 39539
"""The Marionette (receiver) default port of the VMC protocol."""

_SIDES = ("Left", "Right")
_FINGERS = {"Thumb": "Thumb", "Index": "Index", "Middle": "Middle", "Ring": "Ring", "Pinky": "Little"}
_PHALANGES = ("Proximal", "Intermediate", "Distal")

HUMAN_BODY_BONES: tuple[str, ...] = (
    ("Hips", "Spine", "Chest", "UpperChest", "Neck", "Head")
    + tuple(f"{s}{b}" for s in _SIDES for b in ("UpperLeg", "LowerLeg", "Foot", "Toes"))
    + tuple(f"{s}{b}" for s in _SIDES for b in ("Shoulder", "UpperArm", "LowerArm", "Hand"))
    + tuple(f"{s}{f}{p}" for s in _SIDES for f in _FINGERS.values() for p in _PHALANGES)
)
"""The Unity ``HumanBodyBones`` names this module may send (eyes and jaw excepted)."""

_FIXED: dict[str, str] = {"Hips": "Hips", "Neck": "Neck", "Head": "Head"}
for _s in _SIDES:
    _FIXED.update(
        {
            f"{_s}UpLeg": f"{_s}UpperLeg",
            f"{_s}Leg": f"{_s}LowerLeg",
            f"{_s}Foot": f"{_s}Foot",
            f"{_s}Toes": f"{_s}Toes",
            f"{_s}ToeBase": f"{_s}Toes",
            f"{_s}Shoulder": f"{_s}Shoulder",
            f"{_s}Arm": f"{_s}UpperArm",
            f"{_s}ForeArm": f"{_s}LowerArm",
            f"{_s}Hand": f"{_s}Hand",
        }
    )
    for _f, _u in _FINGERS.items():
        for _k, _p in enumerate(_PHALANGES, start=1):
            _FIXED[f"{_s}Hand{_f}{_k}"] = f"{_s}{_u}{_p}"


def humanoid_names(skeleton: Skeleton, upper_chest: bool = True) -> dict[str, str]:
    """BVH joint name -> Unity bone name for the joints of ``skeleton`` that have one."""
    names = set(skeleton.joints)
    out = {j: _FIXED[j] for j in skeleton.joints if j in _FIXED}
    spine: list[str] = []
    if "Spine" in names:
        spine.append("Spine")
        k = 1
        while f"Spine{k}" in names:
            spine.append(f"Spine{k}")
            k += 1
    if spine:
        out[spine[0]] = "Spine"
        if len(spine) >= 3 and upper_chest:
            out[spine[-1]] = "UpperChest"
            out[spine[-2]] = "Chest"
        elif len(spine) >= 2:
            out[spine[-1]] = "Chest"
    return out


def bvh_to_unity_position(p_cm: np.ndarray) -> np.ndarray:
    """BVH (x, y, z) cm -> Unity (-x, y, z) m, over leading dimensions."""
    out = np.asarray(p_cm, dtype=np.float64) * 0.01
    out[..., 0] *= -1.0
    return out


def bvh_to_unity_quat(q: np.ndarray) -> np.ndarray:
    """BVH quaternion (s, x, y, z) -> Unity order and handedness (qx, qy, qz, qw) = (x, -y, -z, s)."""
    q = np.asarray(q, dtype=np.float64)
    return np.stack((q[..., 1], -q[..., 2], -q[..., 3], q[..., 0]), axis=-1)


@dataclass(frozen=True, eq=False)
class VmcMapping:
    """Which joints of a skeleton are sent as which humanoid bones, and how to fold the rest.

    Attributes:
        skeleton: the BVH skeleton the mapping was built from.
        names: Unity bone names of the mapped joints, parents first.
        joints: (bones,) joint index of each mapped joint.
        chains: (bones, L) joint indices from just below the nearest mapped
            ancestor (or from the skeleton root, for Hips) down to the mapped
            joint, left-padded with ``n_joints`` (an identity placeholder).
        hips: row of Hips in ``names``.
        hips_rest_cm: (3,) the Hips rest position in global BVH axes (sum of
            the rest offsets from the skeleton root), cm.
    """

    skeleton: Skeleton
    names: tuple[str, ...]
    joints: np.ndarray
    chains: np.ndarray
    hips: int
    hips_rest_cm: np.ndarray

    @classmethod
    def from_skeleton(cls, skeleton: Skeleton, upper_chest: bool = True) -> VmcMapping:
        """Map ``skeleton`` by joint names; raises SkeletonMismatchError without a ``Hips`` joint."""
        by_joint = humanoid_names(skeleton, upper_chest)
        if "Hips" not in by_joint:
            raise SkeletonMismatchError(
                f"skeleton {skeleton.name or '(unnamed)'!r} has no 'Hips' joint, which the VMC profile needs "
                f"(joints: {', '.join(skeleton.joints[:6])}...)"
            )
        hips_j = skeleton.index("Hips")
        joints: list[int] = []
        chains: list[list[int]] = []
        for j, name in enumerate(skeleton.joints):
            if name not in by_joint:
                continue
            chain = [j]
            p = skeleton.parents[j]
            while p >= 0 and skeleton.joints[p] not in by_joint:
                chain.append(p)
                p = skeleton.parents[p]
            if p < 0 and j != hips_j:
                continue  # a humanoid name outside the Hips tree: no parent to be local to
            joints.append(j)
            chains.append(chain[::-1])
        width = max(len(c) for c in chains)
        pad = skeleton.n_joints
        chain_arr = np.array([[pad] * (width - len(c)) + c for c in chains], dtype=np.intp)
        hips_chain = chains[joints.index(hips_j)]
        rest = np.sum(skeleton.offsets[hips_chain], axis=0)
        names = tuple(by_joint[skeleton.joints[j]] for j in joints)
        return cls(skeleton, names, np.array(joints, dtype=np.intp), chain_arr, joints.index(hips_j), rest)

    @property
    def n_bones(self) -> int:
        return len(self.names)

    @cached_property
    def _one_frame(self) -> _OneFramePlan:
        return _OneFramePlan.build(self)

    def unity_pose(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`unity_poses` of one frame's BVH ``values`` (channels,): root (7,) and bones (bones, 7).

        The same numbers (to float64 rounding) by quaternion forms instead of
        matrices: a few numpy calls on (bones, ...) arrays, for a live sink's
        frame-by-frame use.
        """
        return self._one_frame.pose(np.asarray(values, dtype=np.float64))

    def local_poses(self, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each mapped bone's pose relative to its nearest mapped ancestor, BVH axes.

        ``motion`` is (frames, channels) or (channels,). Returns translations
        (frames, bones, 3) cm and rotation matrices (frames, bones, 3, 3); the
        Hips row is relative to the world (global hip position and rotation).
        """
        motion = np.asarray(motion, dtype=np.float64)
        if motion.ndim == 1:
            motion = motion[None]
        rot = local_matrices(self.skeleton, motion)
        off = joint_offsets(self.skeleton, motion)
        n_frames = motion.shape[0]
        # one identity / zero placeholder joint at index n_joints
        rot = np.concatenate((rot, np.broadcast_to(np.eye(3), (n_frames, 1, 3, 3))), axis=1)
        off = np.concatenate((off, np.zeros((n_frames, 1, 3))), axis=1)
        last = self.chains[:, -1]
        r = rot[:, last]
        p = off[:, last]
        for col in range(self.chains.shape[1] - 2, -1, -1):
            idx = self.chains[:, col]
            r_u = rot[:, idx]
            p = off[:, idx] + (r_u @ p[..., None])[..., 0]
            r = r_u @ r
        return p, r

    def unity_poses(self, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """VMC numbers for ``motion``: root (frames, 7) and bones (frames, bones, 7).

        Each row is ``px py pz qx qy qz qw`` in Unity axes and metres. The
        root row is the hip's displacement from rest with identity rotation;
        the Hips bone row is the hip's rest offset with its global rotation.
        """
        p, r = self.local_poses(motion)
        q = matrix_to_quat(r)
        bones = np.empty(p.shape[:2] + (7,))
        hips_global = p[:, self.hips].copy()
        p[:, self.hips] = self.hips_rest_cm
        bones[..., :3] = bvh_to_unity_position(p)
        bones[..., 3:] = bvh_to_unity_quat(q)
        root = np.zeros((p.shape[0], 7))
        root[:, :3] = bvh_to_unity_position(hips_global - self.hips_rest_cm)
        root[:, 6] = 1.0
        return root, bones


def _hamilton_form() -> np.ndarray:
    """(4, 4, 4) ``H`` with ``(a * b)_k = sum_ij H[k, i, j] a_i b_j`` (Hamilton product, (s, x, y, z))."""
    h = np.zeros((4, 4, 4))
    for i in range(4):
        for j in range(4):
            h[:, i, j] = quat_mul(np.eye(4)[i], np.eye(4)[j])
    return h


def _rotation_form() -> np.ndarray:
    """(3, 3, 4, 4) ``T`` with ``R(q)_kl = sum_ij T[k, l, i, j] q_i q_j`` for a unit quaternion (homogeneous form)."""
    t = np.zeros((3, 3, 4, 4))
    w, x, y, z = range(4)
    terms = {
        (0, 0): [(w, w, 1), (x, x, 1), (y, y, -1), (z, z, -1)],
        (1, 1): [(w, w, 1), (x, x, -1), (y, y, 1), (z, z, -1)],
        (2, 2): [(w, w, 1), (x, x, -1), (y, y, -1), (z, z, 1)],
        (0, 1): [(x, y, 2), (w, z, -2)],
        (1, 0): [(x, y, 2), (w, z, 2)],
        (0, 2): [(x, z, 2), (w, y, 2)],
        (2, 0): [(x, z, 2), (w, y, -2)],
        (1, 2): [(y, z, 2), (w, x, -2)],
        (2, 1): [(y, z, 2), (w, x, 2)],
    }
    for (k, l_), entries in terms.items():
        for i, j, c in entries:
            t[k, l_, i, j] += c
    return t


_HAMILTON_16 = _hamilton_form().reshape(4, 16).T.copy()
"""(16, 4): ``a * b = outer(a, b).ravel() @ _HAMILTON_16``."""
_ROTATION_16 = _rotation_form().reshape(9, 16).T.copy()
"""(16, 9): ``R(q).ravel() = outer(q, q).ravel() @ _ROTATION_16``."""
_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclass(frozen=True, eq=False)
class _OneFramePlan:
    """Index arrays for :meth:`VmcMapping.unity_pose`: the joints the chains use, their angle and position columns.

    A joint's local quaternion is ``q_a(t0) * q_b(t1) * q_c(t2)`` for its
    rotation channels a, b, c (missing ones: angle 0); as each factor is
    ``(cos, sin * axis)`` of the half angle, the product is linear in the 8
    products of one cos-or-sin per factor: ``forms`` (joints, 4, 8) holds the
    coefficients, so one einsum gives every joint's quaternion.
    """

    mapping: VmcMapping
    angle_cols: np.ndarray  # (used, 3) columns of values; n_channels = a 0 (missing channel)
    forms: np.ndarray  # (used, 4, 8)
    rest: np.ndarray  # (used + 1, 3) rest offsets, cm; last row: the placeholder's zero
    pos_rows: np.ndarray  # position channels: row in ``rest``, axis, column of values
    pos_axes: np.ndarray
    pos_cols: np.ndarray
    chains: np.ndarray  # (bones, L) rows of the used joints; ``used`` = identity placeholder

    @classmethod
    def build(cls, mapping: VmcMapping) -> _OneFramePlan:
        sk = mapping.skeleton
        pad = sk.n_joints
        used = sorted({int(j) for j in mapping.chains.ravel() if j != pad})
        row_of = {j: r for r, j in enumerate(used)}
        starts = sk.channel_starts
        angle_cols = np.full((len(used), 3), sk.n_channels, dtype=np.intp)
        forms = np.zeros((len(used), 4, 8))
        pos: list[tuple[int, int, int]] = []
        for r, j in enumerate(used):
            rot = [(k, c[0]) for k, c in enumerate(sk.channels[j]) if c.endswith("rotation")]  # at most 3 (Skeleton)
            axes = [_AXES[a] for _k, a in rot] + [0] * (3 - len(rot))
            angle_cols[r, : len(rot)] = [starts[j] + k for k, _a in rot]
            for m in range(8):  # the cos/sin choice of each factor: bit 2 = first factor
                q = np.eye(4)[0]
                for f in range(3):
                    factor = np.zeros(4)
                    if (m >> (2 - f)) & 1:
                        factor[1 + axes[f]] = 1.0
                    else:
                        factor[0] = 1.0
                    q = quat_mul(q, factor)
                forms[r, :, m] = q
            pos += [(r, _AXES[c[0]], starts[j] + k) for k, c in enumerate(sk.channels[j]) if c.endswith("position")]
        rest = np.zeros((len(used) + 1, 3))
        rest[:-1] = sk.offsets[used]
        row_of[pad] = len(used)
        chains = np.vectorize(row_of.__getitem__, otypes=[np.intp])(mapping.chains)
        p = np.array(pos, dtype=np.intp).reshape(-1, 3)
        return cls(mapping, angle_cols, forms, rest, p[:, 0], p[:, 1], p[:, 2], chains)

    def pose(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root (7,) and bones (bones, 7), Unity axes and metres, of one frame's ``values``."""
        half = np.radians(np.append(values, 0.0)[self.angle_cols]) * 0.5
        cs = np.stack((np.cos(half), np.sin(half)), axis=-1)  # (used, 3, 2)
        mono = (cs[:, 0, :, None, None] * cs[:, 1, None, :, None] * cs[:, 2, None, None, :]).reshape(-1, 8)
        q = np.empty((len(self.rest), 4))
        q[:-1] = np.einsum("um,ukm->uk", mono, self.forms)
        q[-1] = (1.0, 0.0, 0.0, 0.0)
        off = self.rest.copy()
        off[self.pos_rows, self.pos_axes] = values[self.pos_cols]
        last = self.chains[:, -1]
        r, p = q[last], off[last]
        for col in range(self.chains.shape[1] - 2, -1, -1):
            idx = self.chains[:, col]
            qu = q[idx]
            rot = ((qu[:, :, None] * qu[:, None, :]).reshape(-1, 16) @ _ROTATION_16).reshape(-1, 3, 3)
            p = off[idx] + np.einsum("bkl,bl->bk", rot, p)
            r = (qu[:, :, None] * r[:, None, :]).reshape(-1, 16) @ _HAMILTON_16
        r *= np.where(r[:, :1] < 0, -1.0, 1.0) / np.linalg.norm(r, axis=1, keepdims=True)  # unit, s >= 0 (as Shepperd's)
        m = self.mapping
        bones = np.empty((len(r), 7))
        hips_global = p[m.hips].copy()
        p[m.hips] = m.hips_rest_cm
        bones[:, :3] = p * _TO_UNITY_M
        bones[:, 3] = r[:, 1]
        bones[:, 4] = -r[:, 2]
        bones[:, 5] = -r[:, 3]
        bones[:, 6] = r[:, 0]
        root = np.zeros(7)
        root[:3] = (hips_global - m.hips_rest_cm) * _TO_UNITY_M
        root[6] = 1.0
        return root, bones


_TO_UNITY_M = np.array([-0.01, 0.01, 0.01])
"""BVH cm -> Unity m with the X mirror (:func:`bvh_to_unity_position`)."""


class VmcEncoder:
    """One VMC frame as bundle elements: Root/Pos, a Bone/Pos per mapped bone, OK, T.

    The constant parts (addresses, type tags, bone names) are encoded once,
    at construction; pack the result with
    :func:`axisbridge.protocols.osc.pack_elements`.
    """

    ROOT = "/VMC/Ext/Root/Pos"
    BONE = "/VMC/Ext/Bone/Pos"
    OK = "/VMC/Ext/OK"
    TIME = "/VMC/Ext/T"

    def __init__(self, mapping: VmcMapping) -> None:
        self.mapping = mapping
        self._root_head = RowEncoder.named(self.ROOT, ["root"], 7).heads[0]
        self._bones = RowEncoder.named(self.BONE, mapping.names, 7)
        self._ok = element(encode_message(self.OK, "i", 1))
        time_prefix = message_prefix(self.TIME, "f")
        self._time_head = _INT.pack(len(time_prefix) + 4) + time_prefix

    def encode_pose(self, root: np.ndarray, bones: np.ndarray, t: float) -> list[bytes]:
        """Elements for one frame from ``root`` (7,) and ``bones`` (bones, 7) (see :meth:`VmcMapping.unity_poses`)."""
        out = [self._root_head + _SEVEN.pack(*root.tolist())]
        out += self._bones.encode(bones)
        out.append(self._ok)
        out.append(self._time_head + _FLOAT.pack(t))
        return out

    def encode(self, values: np.ndarray, t: float) -> list[bytes]:
        """Elements for one frame of BVH ``values`` (channels,) at sender time ``t`` s."""
        root, bones = self.mapping.unity_pose(values)
        return self.encode_pose(root, bones, t)

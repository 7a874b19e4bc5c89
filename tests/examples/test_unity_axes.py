"""The axis mapping of examples/unity/AxisbridgeHumanoid.cs, checked on the demo take's calc frames.

The C# maps calc Q (s, x, y, z; BVH axes) to ``new Quaternion(x, -y, -z, s)``
and calc X (n, e, d) to ``new Vector3(-n, -d, e)``. Here the same formulas,
with Unity's own ``Quaternion * Vector3`` arithmetic, must carry every bone's
T-pose offset to where calc X puts its child joint, in Unity axes, and send
the Axis T-pose's left, up and face directions to Unity's left (-X), up (+Y)
and forward (+Z). C# cannot be compiled here: the test pins the two formula
lines in the script's source.
"""

from __future__ import annotations

import numpy as np
from _entrypoints import ROOT

import axisbridge as ab
from axisbridge.data import demo_path

SCRIPT = ROOT / "examples" / "unity" / "AxisbridgeHumanoid.cs"
M = np.diag([-1.0, 1.0, 1.0])  # BVH -> Unity axes, the mirror of docs/vmc.md


def unity_rotation(q: np.ndarray) -> np.ndarray:
    """``UnityRotation``: calc (s, x, y, z) -> Unity (x, y, z, w) = (x, -y, -z, s); rows of q at once."""
    s, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([x, -y, -z, s], axis=-1)


def unity_position(X: np.ndarray) -> np.ndarray:
    """``UnityPosition``: calc X (n, e, d) -> Unity (-n, -d, e)."""
    n, e, d = np.moveaxis(X, -1, 0)
    return np.stack([-n, -d, e], axis=-1)


def unity_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Unity's ``Quaternion * Vector3`` (UnityCsReference Quaternion.cs), q as (x, y, z, w), on rows."""
    qx, qy, qz, qw = np.moveaxis(q, -1, 0)
    x, y, z = qx * 2, qy * 2, qz * 2
    xx, yy, zz, xy, xz, yz = qx * x, qy * y, qz * z, qx * y, qx * z, qy * z
    wx, wy, wz = qw * x, qw * y, qw * z
    px, py, pz = np.moveaxis(v, -1, 0)
    return np.stack(
        [
            (1 - (yy + zz)) * px + (xy - wz) * py + (xz + wy) * pz,
            (xy + wz) * px + (1 - (xx + zz)) * py + (yz - wx) * pz,
            (xz - wy) * px + (yz + wx) * py + (1 - (xx + yy)) * pz,
        ],
        axis=-1,
    )


def test_the_script_uses_the_formulas_checked_here() -> None:
    source = SCRIPT.read_text(encoding="utf-8")
    assert "new Quaternion(q[k + 1], -q[k + 2], -q[k + 3], q[k])" in source
    assert "new Vector3(-x[k], -x[k + 2], x[k + 1])" in source


def test_t_pose_directions_land_on_unity_s_left_up_and_forward() -> None:
    # BVH T-pose: left +X, up +Y, face +Z; as calc N-E-D vectors: (1, 0, 0), (0, 0, -1), (0, 1, 0)
    assert unity_position(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])).tolist() == [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]
    assert unity_rotation(np.array([1.0, 0, 0, 0])).tolist() == [0, 0, 0, 1]  # identity stays the identity (Unity x, y, z, w)


def test_mapped_rotations_carry_each_bone_to_its_child_as_calc_x_says() -> None:
    take = ab.load(demo_path())
    calc = take.to_calc()
    sk = take.skeleton
    index = {name: i for i, name in enumerate(calc.bones)}
    pairs = [(index[sk.joints[p]], index[name], j) for j, (name, p) in enumerate(zip(sk.joints, sk.parents)) if p >= 0]
    assert len(pairs) == len(sk.joints) - 1
    X = unity_position(calc.X.astype(np.float32).astype(np.float64))  # (frames, bones, 3) Unity metres, as the wire carries it
    Q = unity_rotation(calc.Q.astype(np.float32).astype(np.float64))
    moved = 0.0
    for parent, child, joint in pairs:
        offset_unity = M @ (sk.offsets[joint] / 100.0)  # the child's T-pose offset, Unity metres (no position channels below the root)
        predicted = unity_rotate(Q[:, parent], np.broadcast_to(offset_unity, (len(X), 3)))
        np.testing.assert_allclose(predicted, X[:, child] - X[:, parent], atol=2e-5, err_msg=sk.joints[joint])
        moved = max(moved, float(np.abs(predicted - offset_unity).max()))
    assert moved > 0.1  # the take bends the limbs: the check is not on identity rotations only

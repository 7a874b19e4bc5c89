"""Build axisbridge/data/demo_walk.bvh: a real walk retargeted onto the Axis Neuron skeleton.

Source: ../shared/data/meredith_walk.bvh (omimo/PyMO demos, MIT (c) 2016-2017
Omid Alemi), 1064 frames at 120 Hz, or the copy in tests/data. Retargeting is
``retarget_to_axis(keep_contacts=True)`` (axisbridge/retarget.py): every Axis
joint with a counterpart takes the counterpart's global rotation times a fixed
rest alignment, the spine and neck joints are spread between their neighbours
by slerp, and the hip follows the feet: each frame step the heel or toe the
capture moved least keeps its place in 3D, as a foot on the ground does; the
take is then levelled as a rigid whole onto the floor. The fingers rest
slightly curled (:data:`FINGER_CURL_DEG`). Motion values are written to 4
decimals, so a rebuild is byte for byte the bundled file.

Run from the project root:

    python scripts/make_demo_take.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from axisbridge.formats.bvh import read_bvh, write_bvh
from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose
from axisbridge.kinematics.rotations import euler_to_quat, quat_mul
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.retarget import retarget_to_axis
from axisbridge.take import Take

ROOT = Path(__file__).resolve().parents[1]
SOURCE = next(
    (d / "meredith_walk.bvh" for d in (ROOT.parent / "shared" / "data", ROOT / "tests" / "data") if (d / "meredith_walk.bvh").is_file()),
    ROOT / "tests" / "data" / "meredith_walk.bvh",
)
"""The capture: ../shared/data beside the project root, else the copy a clone ships in tests/data."""
OUT = ROOT / "axisbridge" / "data" / "demo_walk.bvh"
FINGER_CURL_DEG = {1: 12.0, 2: 18.0, 3: 10.0}
"""A relaxed curl about the hand's forward axis (Z), relative to the parent, by finger joint 1-3 (deg)."""


def curl_fingers(take: Take) -> Take:
    """``take`` with its finger joints relaxed (``FINGER_CURL_DEG``, left hand positive about Z, right negative)."""
    sk = take.skeleton
    pos, g = forward_kinematics(sk, take.motion)
    for j, (name, parent) in enumerate(zip(sk.joints, sk.parents)):
        if "Hand" in name and name[-1] in "123" or "InHand" in name:
            k = int(name[-1]) if name[-1] in "123" else 0
            sign = 1.0 if name.startswith("Left") else -1.0
            local = euler_to_quat(np.array([0.0, 0.0, sign * FINGER_CURL_DEG.get(k, 0.0)]), "YXZ")
            g[:, j] = quat_mul(g[:, parent], local)
    return Take(sk, motion_from_pose(sk, g, pos[:, 0]), take.frame_time, take.name)


def main() -> None:
    if sys.argv[1:]:
        print(f"make_demo_take: takes no options, got {' '.join(sys.argv[1:])}", file=sys.stderr)
        sys.exit(2)
    if not SOURCE.is_file():
        sys.exit(f"make_demo_take: no {SOURCE.name} in ../shared/data or tests/data")
    walk = retarget_to_axis(read_bvh(SOURCE), target=axis_neuron_skeleton(name="demo"), name="demo", keep_contacts=True)
    take = curl_fingers(walk)
    write_bvh(Take(take.skeleton, np.round(take.motion, 4), take.frame_time, "demo"), OUT)
    print(f"wrote {OUT} ({take.n_frames} frames, {take.skeleton.n_joints} joints)")


if __name__ == "__main__":
    main()

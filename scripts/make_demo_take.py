"""Build axisbridge/data/demo_walk.bvh: a real walk retargeted onto the Axis Neuron skeleton.

Source: ../shared/data/meredith_walk.bvh (omimo/PyMO demos, MIT (c) 2016-2017
Omid Alemi), 1064 frames at 120 Hz. Retargeting is
``retarget_to_axis(keep_contacts=True, pin_vertical=True)``
(axisbridge/retarget.py): every Axis joint with a counterpart takes
the counterpart's global rotation times a fixed rest alignment, the spine and
neck joints are spread between their neighbours by slerp, and the hip follows
the feet: each frame step the heel or toe the capture moved least keeps its
place in 3D, as a foot on the ground does; the take is then levelled as a rigid
whole onto the floor (the ground under the walk even to within about 4.4 cm).
The fingers rest slightly curled. Options, for the builds before:

* ``--flat-floor``: the planted point kept still only horizontally and the lowest
  point stood on the floor every frame (the demo from 2026-12-16 23:00 to
  2026-12-23 UTC; its planted points then move up and down, 16 cm/min of the
  sensor solver's hip drift on it);
* ``--scaled-hip``: the hip path only scaled by the ratio of leg lengths (the
  demo before that; its planted heels and toes slide 84 cm over the walk).

Run from the project root:

    python scripts/make_demo_take.py [--flat-floor | --scaled-hip]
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
    if not SOURCE.is_file():
        sys.exit(f"make_demo_take: no {SOURCE.name} in ../shared/data or tests/data")
    flat, scaled = "--flat-floor" in sys.argv, "--scaled-hip" in sys.argv
    walk = retarget_to_axis(
        read_bvh(SOURCE), target=axis_neuron_skeleton(name="demo"), name="demo", keep_contacts=not scaled, pin_vertical=not (flat or scaled)
    )
    take = curl_fingers(walk)
    write_bvh(Take(take.skeleton, np.round(take.motion, 4), take.frame_time, "demo"), OUT)
    print(f"wrote {OUT} ({take.n_frames} frames, {take.skeleton.n_joints} joints)")


if __name__ == "__main__":
    main()

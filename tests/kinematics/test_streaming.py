"""The small-batch live path (SmallBatchFk, LiveCalc) against the offline conversions."""

from __future__ import annotations

import numpy as np
import pytest

from axisbridge.data import demo_path
from axisbridge.errors import SkeletonMismatchError
from axisbridge.formats.bvh import read_bvh
from axisbridge.kinematics.calc_convert import calc_arrays, contact_point_positions, foot_joints
from axisbridge.kinematics.fk import SmallBatchFk, forward_kinematics
from axisbridge.kinematics.rotations import quat_angle
from axisbridge.kinematics.sensor import SensorModel
from axisbridge.kinematics.streaming import LiveCalc
from axisbridge.model.presets import CALC_BONES_21, axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take, take_to_calc


def random_walk(skeleton: Skeleton, frames: int, seed: int, step_deg: float = 6.0) -> np.ndarray:
    """Random-walk angles (any orientation, past 90 degrees: every Shepperd branch) and a wandering hip."""
    rng = np.random.default_rng(seed)
    motion = rng.uniform(-180.0, 180.0, skeleton.n_channels) + np.cumsum(rng.normal(0.0, step_deg, (frames, skeleton.n_channels)), axis=0)
    pos = skeleton.position_columns[0]
    motion[:, pos[pos >= 0]] = skeleton.offsets[0][pos >= 0] + np.cumsum(rng.normal(0.0, 1.0, (frames, int((pos >= 0).sum()))), axis=0)
    return motion


def mixed() -> Skeleton:
    """Several rotation orders, a joint with one rotation channel, one with none, an offset position channel."""
    return Skeleton(
        joints=("Hips", "Spine", "Neck", "Head", "LeftLeg", "LeftFoot", "RightLeg", "RightFoot"),
        parents=(-1, 0, 1, 2, 0, 4, 0, 6),
        offsets=[[0, 90, 0], [0, 10, 0], [0, 30, 0], [0, 10, 0], [10, -5, 0], [0, -40, 0], [-10, -5, 0], [0, -40, 0]],
        channels=[
            ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
            ("Yrotation", "Zrotation", "Xrotation"),
            ("Xrotation",),
            (),
            ("Zrotation", "Yrotation", "Xrotation"),
            ("Yposition", "Xrotation", "Yrotation", "Zrotation"),
            ("Yrotation", "Xrotation", "Zrotation"),
            ("Xrotation", "Zrotation"),
        ],
        end_sites={"LeftFoot": [0, -3, 12], "Head": [0, 8, 0]},
    )


@pytest.mark.parametrize("sk", [axis_neuron_skeleton(), mixed()], ids=["axis", "mixed"])
@pytest.mark.parametrize("frames", [1, 5])
def test_small_batch_fk_matches_forward_kinematics(sk: Skeleton, frames: int) -> None:
    motion = random_walk(sk, frames, seed=frames)
    pos, rot = forward_kinematics(sk, motion, quaternions=False)
    fk = SmallBatchFk(sk)
    for _ in range(2):  # the second call reuses the buffers
        glob = fk.transforms(motion)[:, fk.rank]
        np.testing.assert_allclose(glob[..., :3, 3], pos, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(glob[..., :3, :3], rot, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(glob[..., 3, :], np.broadcast_to([0.0, 0.0, 0.0, 1.0], glob[..., 3, :].shape))


def running_floor_contact(take: Take, sensor: SensorModel | None) -> np.ndarray:
    """The file conversion's contact with the live floor: the lowest foot point seen so far."""
    sk = take.skeleton
    pos, quat = forward_kinematics(sk, take.motion)
    floor = np.minimum.accumulate(contact_point_positions(sk, pos, quat, foot_joints(sk))[..., 1].min(axis=-1))
    bones = tuple(sk.joints) if sk.n_joints < 20 else None
    calc = take_to_calc(take, causal=True, sensor=sensor)
    return calc_arrays(sk, pos, quat, calc.bones if bones is None else bones, take.frame_time, pos[0, 0], sensor, True, floor)[-1]


@pytest.mark.parametrize("sk", [axis_neuron_skeleton(), mixed()], ids=["axis", "mixed"])
@pytest.mark.parametrize("actors", [1, 3, 8])
@pytest.mark.parametrize("mounted", [False, True])
def test_live_calc_matches_the_causal_file_conversion_on_random_takes(sk: Skeleton, actors: int, mounted: bool) -> None:
    sensor = SensorModel({sk.joints[1]: (0.5, 0.5, -0.5, 0.5), sk.joints[-1]: (0.0, 1.0, 0.0, 0.0)}) if mounted else None
    frames = 30
    takes = [Take(sk, random_walk(sk, frames, seed=100 + k), 1 / 120) for k in range(actors)]
    files = [take_to_calc(t, causal=True, sensor=sensor) for t in takes]
    contacts = [running_floor_contact(t, sensor) for t in takes]
    live = LiveCalc(sk, frame_time=1 / 120, sensor=sensor)
    names = [f"actor{k}" for k in range(actors)]
    for i in range(frames):
        out = live.push_many(names, np.stack([t.motion[i] for t in takes]))
        for k in range(actors):
            ref = files[k]
            np.testing.assert_allclose(out.contact[k], contacts[k][i], rtol=1e-9, atol=1e-9, err_msg=f"contact actor {k} frame {i}")
            for key in ("X", "V", "A", "W"):
                got, want = getattr(out, key)[k], getattr(ref, key)[i]
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=f"{key} actor {k} frame {i}")
            # Q: the same rotation (the live sign continuity is the three-frame window's, not the whole take's)
            assert np.degrees(quat_angle(out.Q[k], ref.Q[i])).max() < 1e-9
        if actors == 1:
            np.testing.assert_allclose(out.origin, files[0].origin, atol=1e-12)


def test_live_calc_contact_equals_the_file_conversion_on_a_walk() -> None:
    # the random takes above keep their feet off the floor after the first frame: a walk exercises the heel and
    # toe points, both ramps and the per-foot choice, in two actors a few frames apart
    from axisbridge_simulator.gait import walk_take

    walk = walk_take(3.0, seed=3)
    contact = running_floor_contact(walk, None)
    assert 0.2 < np.mean(contact > 0.5) < 0.9 and np.mean((contact > 0.0) & (contact < 1.0)) > 0.02  # ramps in use
    live = LiveCalc(walk.skeleton, frame_time=walk.frame_time)
    for i in range(walk.n_frames - 7):
        out = live.push_many(["a", "b"], np.stack([walk.motion[i + 7], walk.motion[i]]))
        np.testing.assert_allclose(out.contact[1], contact[i], rtol=1e-9, atol=1e-9, err_msg=f"frame {i}")  # "b": the walk from 0


def test_live_calc_without_feet_and_with_a_bone_subset() -> None:
    """A skeleton without feet (contact 0) and the 21 Axis calc bones: every field still the causal file's."""
    arm = Skeleton(
        joints=("Root", "Arm", "Hand"),
        parents=(-1, 0, 1),
        offsets=[[0, 100, 0], [10, 0, 0], [20, 0, 0]],
        channels=[
            ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
            ("Zrotation", "Xrotation", "Yrotation"),
            ("Zrotation", "Xrotation", "Yrotation"),
        ],
        end_sites={"Hand": [5, 0, 0]},
    )
    for sk, bones in ((arm, None), (axis_neuron_skeleton(), CALC_BONES_21)):
        take = Take(sk, random_walk(sk, 20, seed=3), 1 / 120)
        ref = take_to_calc(take, bones=bones, causal=True)
        live = LiveCalc(sk, bones=bones, frame_time=1 / 120)
        for i in range(take.n_frames):
            out = live.push(take.motion[i], "x")
            for key in ("X", "V", "A", "W"):
                np.testing.assert_allclose(getattr(out, key)[0], getattr(ref, key)[i], rtol=1e-9, atol=1e-9, err_msg=f"{key} frame {i}")
            assert np.degrees(quat_angle(out.Q[0], ref.Q[i])).max() < 1e-9
            if foot_joints(sk) is None:
                assert np.all(out.contact == 0.0)


def fingerless() -> Skeleton:
    """The Axis Neuron skeleton without its 38 finger joints (hands end at the wrist)."""
    sk = axis_neuron_skeleton()
    keep = [i for i, j in enumerate(sk.joints) if "Hand" not in j or j.endswith("Hand")]
    new = {old: k for k, old in enumerate(keep)}
    names = {sk.joints[i] for i in keep}
    return Skeleton(
        joints=tuple(sk.joints[i] for i in keep),
        parents=tuple(-1 if sk.parents[i] < 0 else new[sk.parents[i]] for i in keep),
        offsets=sk.offsets[keep],
        channels=[sk.channels[i] for i in keep],
        end_sites={k: v for k, v in sk.end_sites.items() if k in names},
    )


def _depth(sk: Skeleton, j: int) -> int:
    d = 0
    while sk.parents[j] >= 0:
        j, d = sk.parents[j], d + 1
    return d


@pytest.mark.parametrize(
    ("sk", "joints"),
    [
        (axis_neuron_skeleton(), CALC_BONES_21),
        (axis_neuron_skeleton(), ("LeftHandPinky3",)),  # one deep chain: every level, one joint each
        (axis_neuron_skeleton(), ("RightFoot", "Head", "RightHandThumb1")),
        (mixed(), ("Head", "RightFoot")),  # a 1-channel and a 0-channel joint, a position channel off the chain
        (mixed(), ("Hips",)),  # the root alone: no level at all
        (fingerless(), ("LeftHand", "RightFoot")),
    ],
    ids=["axis-21", "axis-pinky", "axis-mixed-depths", "mixed", "mixed-root", "fingerless"],
)
def test_pruned_small_batch_fk_is_the_full_one_on_the_joints_it_keeps(sk: Skeleton, joints: tuple[str, ...]) -> None:
    motion = random_walk(sk, 3, seed=7)
    full = SmallBatchFk(sk)
    pruned = SmallBatchFk(sk, joints)
    want: set[int] = set()
    for name in joints:  # the closure: the joints and every ancestor, nothing else
        j = sk.index(name)
        while j >= 0:
            want.add(j)
            j = sk.parents[j]
    assert set(pruned.joints) == want
    assert all(pruned.rank[j] == k for k, j in enumerate(pruned.joints))
    assert np.all(np.delete(pruned.rank, list(want)) == -1)
    assert len(pruned._levels) == max(_depth(sk, j) for j in want)  # the levels the deepest kept joint needs
    ref = full.transforms(motion)[:, full.rank[list(pruned.joints)]]
    for _ in range(2):  # the second call reuses the buffers
        # the same products (bit for bit here; batched in other shapes, so another BLAS may round differently)
        np.testing.assert_allclose(pruned.transforms(motion), ref, rtol=0, atol=1e-12)


def test_the_21_axis_bones_prune_the_fingers() -> None:
    live = LiveCalc(axis_neuron_skeleton(), bones=CALC_BONES_21)
    assert len(live._fk.joints) == 21 and len(live._fk._levels) < len(SmallBatchFk(axis_neuron_skeleton())._levels)


@pytest.mark.parametrize(
    ("sk", "bones"),
    [
        (axis_neuron_skeleton(), "21"),  # fingers pruned
        (axis_neuron_skeleton(), ("LeftHandPinky3", "Spine")),  # a deep bone: its whole chain, nothing else
        (axis_neuron_skeleton(), ("Head",)),  # the feet (contact) and the root (origin) are not bones
        (fingerless(), None),  # no fingers at all: the default 21 bones are the whole skeleton
        (mixed(), ("Neck", "LeftLeg")),
    ],
    ids=["axis-21", "axis-deep", "axis-head", "fingerless", "mixed"],
)
@pytest.mark.parametrize("mounted", [False, True])
def test_live_calc_on_a_bone_subset_is_the_full_computation(sk: Skeleton, bones: tuple[str, ...] | str | None, mounted: bool) -> None:
    """LiveCalc on a subset of bones (pruned FK) equals LiveCalc on every joint (nothing pruned), to 1e-12."""
    bones = CALC_BONES_21 if bones == "21" else bones
    every = tuple(sk.joints)
    picked = bones or CALC_BONES_21
    sensor = SensorModel({picked[0]: (0.5, 0.5, -0.5, 0.5), picked[-1]: (0.0, 1.0, 0.0, 0.0)}) if mounted else None
    sub = LiveCalc(sk, bones=bones, frame_time=1 / 120, sensor=sensor)
    full = LiveCalc(sk, bones=every, frame_time=1 / 120, sensor=sensor)
    assert len(full._fk.joints) == sk.n_joints
    if set(sub.bones) != set(every):
        assert len(sub._fk.joints) < sk.n_joints
    cols = [every.index(b) for b in sub.bones]
    names = [f"actor{k}" for k in range(4)]
    motions = [random_walk(sk, 25, seed=40 + k) for k in range(4)]
    for i in range(25):
        batch = names[: 2 + i % 3] if i % 4 else names[::-1]  # varying batches, unsorted order
        values = np.stack([motions[names.index(n)][i] for n in batch])
        a, b = sub.push_many(batch, values), full.push_many(batch, values)
        assert a.bones == sub.bones
        for key in ("X", "V", "Q", "A", "W"):
            np.testing.assert_allclose(getattr(a, key), getattr(b, key)[:, cols], rtol=0, atol=1e-12, err_msg=f"{key} frame {i}")
        np.testing.assert_allclose(a.contact, b.contact, rtol=0, atol=1e-12, err_msg=f"contact frame {i}")


def test_push_many_refuses_bad_shapes_with_typed_errors() -> None:
    sk = axis_neuron_skeleton()
    live = LiveCalc(sk)
    with pytest.raises(SkeletonMismatchError, match=r"need \(2, 180\)"):
        live.push_many(["a", "b"], np.zeros((2, 179)))
    with pytest.raises(SkeletonMismatchError, match=r"need \(1, 180\)"):
        live.push(np.zeros(354))
    with pytest.raises(ValueError, match="at least one actor"):
        live.push_many([], np.zeros((0, 180)))
    assert live.push_many(["a", "b"], np.zeros((2, 180))).n_frames == 2  # still usable after the refusals


def test_small_batch_fk_refuses_non_integer_joints() -> None:
    with pytest.raises(TypeError, match="1.7"):
        SmallBatchFk(axis_neuron_skeleton(), [0, 1.7])  # type: ignore[list-item]


def test_calc_frame_index_is_checked() -> None:
    calc = read_bvh(demo_path()).slice(0, 5).to_calc()
    np.testing.assert_array_equal(calc.frame(-1).X, calc.X[-1:])
    with pytest.raises(IndexError, match="out of range for 5 frames"):
        calc.frame(5)
    with pytest.raises(IndexError):
        calc.frame(-6)


@pytest.mark.parametrize("bones", [None, 21], ids=["59 bones", "21 bones"])
def test_live_calc_of_8_demo_actors_matches_the_causal_file_conversion(bones: int | None) -> None:
    """The hub's case: 8 actors of the bundled demo take (59 joints), each a few frames into it, converted in one batch per tick."""
    from axisbridge.kinematics.calc_convert import motion_to_calc
    from axisbridge.model.presets import calc_bones_for

    take = read_bvh(demo_path())
    frames, shift = 150, 37
    names = calc_bones_for(take.skeleton, bones) if bones else None
    motions = [take.motion[k * shift : k * shift + frames] for k in range(8)]
    files = [motion_to_calc(take.skeleton, m, take.frame_time, names, causal=True) for m in motions]
    contacts = [running_floor_contact(Take(take.skeleton, m, take.frame_time), None) for m in motions]
    live = LiveCalc(take.skeleton, bones=names, frame_time=take.frame_time)
    actors = [f"actor{k}" for k in range(8)]
    for i in range(frames):
        out = live.push_many(actors, np.stack([m[i] for m in motions]))
        for k, ref in enumerate(files):
            np.testing.assert_allclose(out.contact[k], contacts[k][i], rtol=1e-9, atol=1e-9, err_msg=f"contact actor {k} frame {i}")
            for key in ("X", "V", "A", "W"):
                np.testing.assert_allclose(
                    getattr(out, key)[k], getattr(ref, key)[i], rtol=1e-9, atol=1e-9, err_msg=f"{key} actor {k} frame {i}"
                )
            assert np.degrees(quat_angle(out.Q[k], ref.Q[i])).max() < 1e-9, f"Q actor {k} frame {i}"

"""OSC encoder, VMC mapping and the OSC sink, checked against python-osc and real UDP on loopback."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_server import AsyncIOOSCUDPServer
from scipy.spatial.transform import Rotation

from axisbridge.errors import AxisBridgeError, ConfigError, SkeletonMismatchError
from axisbridge.hub.hub import Hub
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Source
from axisbridge.plugin.registry import sink_from_uri
from axisbridge.protocols.osc import BUNDLE_HEADER, OscEncodeError, RowEncoder, encode_bundle, encode_message, osc_string, pack_bundles
from axisbridge.protocols.vmc import VmcEncoder, VmcMapping, bvh_to_unity_quat, humanoid_names
from axisbridge_plugins.sinks.osc import OscSink

SKELETON = axis_neuron_skeleton(name="demo")
MIRROR = np.diag([-1.0, 1.0, 1.0])
H = np.sqrt(0.5)


def tpose() -> np.ndarray:
    v = np.zeros(SKELETON.n_channels)
    v[1] = SKELETON.offsets[0, 1]
    return v


def set_rotation(values: np.ndarray, skeleton: Skeleton, joint: str, **angles: float) -> None:
    """Set the rotation channels of ``joint`` by axis letter, e.g. ``Y=90``."""
    j = skeleton.index(joint)
    for axis, col in zip(skeleton.joint_rotation_orders[j], skeleton.rotation_columns[j]):
        values[col] = angles.get(axis, 0.0)


def random_pose(rng: np.random.Generator, skeleton: Skeleton = SKELETON) -> np.ndarray:
    v = rng.uniform(-60.0, 60.0, skeleton.n_channels)
    for j in range(skeleton.n_joints):
        for axis, col in enumerate(skeleton.position_columns[j]):
            if col >= 0:
                v[col] = skeleton.offsets[j, axis] + rng.uniform(-20, 20)
    return v


# ------------------------------------------------------------------ encoder
@pytest.mark.parametrize("text", ["", "a", "ab", "abc", "abcd", "abcde", "LeftIndexIntermediate"])
def test_messages_are_byte_identical_to_python_osc_builder(text: str) -> None:
    ours = encode_message("/test/addr" + text, "sifs", text, -7, 1.25, "x")
    b = OscMessageBuilder("/test/addr" + text)
    for value, kind in ((text, "s"), (-7, "i"), (1.25, "f"), ("x", "s")):
        b.add_arg(value, kind)
    assert ours == b.build().dgram
    assert len(ours) % 4 == 0
    parsed = OscMessage(ours)
    assert parsed.address == "/test/addr" + text
    assert parsed.params == [text, -7, 1.25, "x"]


def test_bundle_parses_with_immediate_timetag() -> None:
    msgs = [encode_message("/a", "f", 0.5), encode_message("/b/c", "si", "root", 3)]
    dgram = encode_bundle(msgs)
    assert dgram.startswith(b"#bundle\x00") and dgram[8:16] == (1).to_bytes(8, "big")
    bundle = OscBundle(dgram)
    assert bundle.timestamp == 0  # python-osc's IMMEDIATELY
    assert [(m.address, m.params) for m in bundle] == [("/a", [0.5]), ("/b/c", ["root", 3])]


@pytest.mark.parametrize(
    "call",
    [
        lambda: encode_message("no/slash", "f", 1.0),
        lambda: encode_message("/a", "d", 1.0),
        lambda: encode_message("/a", "ff", 1.0),
        lambda: encode_message("/a", "i", 2**40),
        lambda: encode_message("/a", "s", 5),
        lambda: encode_message("/a", "f", "x"),
        lambda: osc_string("a\x00b"),
    ],
)
def test_bad_messages_raise_typed_errors(call: Callable[[], Any]) -> None:
    with pytest.raises(OscEncodeError) as info:
        call()
    assert isinstance(info.value, AxisBridgeError)


def test_row_encoder_matches_message_encoder() -> None:
    rng = np.random.default_rng(1)
    values = rng.normal(size=(3, 7)).astype(np.float32)
    named = RowEncoder.named("/VMC/Ext/Bone/Pos", ["Hips", "Spine", "LeftThumbDistal"], 7).encode(values)
    for el, name, row in zip(named, ["Hips", "Spine", "LeftThumbDistal"], values):
        msg = encode_message("/VMC/Ext/Bone/Pos", "sfffffff", name, *map(float, row))
        assert el == len(msg).to_bytes(4, "big") + msg
    addressed = RowEncoder.addressed(["/x/a", "/x/bb"], 7).encode(values[:2])
    assert OscMessage(addressed[1][4:]).params == pytest.approx(values[1].tolist())
    with pytest.raises(OscEncodeError):
        RowEncoder.addressed(["/x/a"], 7).encode(values)


@settings(max_examples=60, deadline=None)
@given(
    sizes=st.lists(st.integers(0, 40), min_size=0, max_size=80),
    max_datagram=st.integers(200, 1500),
)
def test_split_respects_max_datagram_and_keeps_every_message_once(sizes: list[int], max_datagram: int) -> None:
    msgs = [encode_message(f"/m/{i}", "s" + "f" * (n % 5), "x" * n, *([0.5] * (n % 5))) for i, n in enumerate(sizes)]
    datagrams = pack_bundles(msgs, max_datagram)
    assert all(len(d) <= max_datagram for d in datagrams)
    assert all(len(d) > len(BUNDLE_HEADER) for d in datagrams)  # no empty bundle
    got = [m.address for d in datagrams for m in OscBundle(d)]
    assert got == [f"/m/{i}" for i in range(len(sizes))]
    # greedy packing is minimal: no two neighbouring bundles would fit in one
    for a, b in zip(datagrams, datagrams[1:]):
        assert len(a) + len(b) - len(BUNDLE_HEADER) > max_datagram


def test_a_message_that_fills_a_datagram_exactly_is_one_bundle() -> None:
    msg = encode_message("/fill", "s", "x" * (1472 - len(BUNDLE_HEADER) - 4 - 16))  # bundle header + size + message
    assert len(BUNDLE_HEADER) + 4 + len(msg) == 1472
    datagrams = pack_bundles([msg, msg], 1472)
    assert [len(d) for d in datagrams] == [1472, 1472]
    assert [m.address for d in datagrams for m in OscBundle(d)] == ["/fill", "/fill"]


def test_a_message_too_large_for_any_datagram_is_refused() -> None:
    big = encode_message("/big", "s", "x" * 300)
    with pytest.raises(OscEncodeError, match="max_datagram"):
        pack_bundles([big], 256)


# -------------------------------------------------------------- VMC mapping
def test_axis_neuron_mapping_names() -> None:
    names = humanoid_names(SKELETON)
    assert names["Spine"] == "Spine" and names["Spine2"] == "Chest" and names["Spine3"] == "UpperChest"
    assert "Spine1" not in names
    assert names["RightForeArm"] == "RightLowerArm" and names["LeftUpLeg"] == "LeftUpperLeg"
    assert names["LeftHandPinky3"] == "LeftLittleDistal" and names["RightHandThumb1"] == "RightThumbProximal"
    assert not any(j.endswith(k) for j in names for k in ("InHandIndex", "InHandPinky"))
    mapping = VmcMapping.from_skeleton(SKELETON)
    assert mapping.n_bones == 50 and len(set(mapping.names)) == 50
    assert "LeftToes" not in mapping.names and "RightToes" not in mapping.names
    no_upper = humanoid_names(SKELETON, upper_chest=False)
    assert no_upper["Spine3"] == "Chest" and "UpperChest" not in no_upper.values()


def _axis_studio_like() -> Skeleton:
    joints = ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Neck1", "Head", "LeftShoulder", "LeftArm")
    parents = (-1, 0, 1, 2, 3, 4, 5, 3, 7)
    offsets = [(0, 90, 0), (0, 10, 0), (0, 10, 0), (0, 10, 0), (0, 10, 0), (0, 5, 0), (0, 5, 0), (3, 8, 0), (12, 0, 0)]
    chans = [("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")] + [("Yrotation", "Xrotation", "Zrotation")] * 8
    return Skeleton(joints, parents, offsets, chans, {}, "studio")


def test_mapping_is_built_by_name_and_folds_unmapped_joints() -> None:
    sk = _axis_studio_like()
    mapping = VmcMapping.from_skeleton(sk)
    assert mapping.names == ("Hips", "Spine", "Chest", "UpperChest", "Neck", "Head", "LeftShoulder", "LeftUpperArm")
    v = np.zeros(sk.n_channels)
    v[1] = 90.0
    set_rotation(v, sk, "Neck1", X=30.0)  # unmapped: must end up in Head's local rotation
    _root, bones = mapping.unity_poses(v)
    head = bones[0, mapping.names.index("Head")]
    expected = Rotation.from_euler("x", 30, degrees=True).as_quat()  # x, y, z, w (mirror keeps an X rotation)
    np.testing.assert_allclose(head[3:], expected, atol=1e-9)
    # Neck1's offset, plus Head's offset turned by Neck1's 30 degrees about X (cm -> m)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    np.testing.assert_allclose(head[:3], [0, 0.05 + 0.05 * c, 0.05 * s], atol=1e-9)
    with pytest.raises(SkeletonMismatchError, match="Hips"):
        VmcMapping.from_skeleton(Skeleton(("Root",), (-1,), [(0, 0, 0)], [("Yrotation",)], {}))


def test_tpose_gives_identity_local_rotations_and_rest_offsets() -> None:
    mapping = VmcMapping.from_skeleton(SKELETON)
    root, bones = mapping.unity_poses(tpose())
    np.testing.assert_allclose(root[0], [0, 0, 0, 0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(bones[0, :, 3:], np.tile([0, 0, 0, 1.0], (50, 1)), atol=1e-12)
    hips = bones[0, mapping.names.index("Hips")]
    np.testing.assert_allclose(hips[:3], [0, 0.95729, 0], atol=1e-12)
    # Unity: the body's right is +X (BVH: -X)
    np.testing.assert_allclose(bones[0, mapping.names.index("RightLowerArm"), :3], [0.2725, 0, 0], atol=1e-12)
    np.testing.assert_allclose(bones[0, mapping.names.index("LeftUpperLeg"), :3], [-0.09625, -0.01639, 0], atol=1e-12)


_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


@settings(max_examples=60, deadline=None)
@given(
    orders=st.lists(st.sampled_from(_ORDERS + ("Z", "XY")), min_size=SKELETON.n_joints, max_size=SKELETON.n_joints),
    positions=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_one_frame_path_gives_the_numbers_of_the_matrix_path(orders: list[str], positions: bool, seed: int) -> None:
    """unity_pose (the live sink's path) against unity_poses (checked against scipy FK above), any rotation order."""
    channels = [(("Xposition", "Yposition", "Zposition") if positions or j == 0 else ()) + tuple(f"{a}rotation" for a in o)
                for j, o in enumerate(orders)]  # fmt: skip
    skeleton = SKELETON.with_channels(channels)
    mapping = VmcMapping.from_skeleton(skeleton)
    values = np.random.default_rng(seed).uniform(-400, 400, skeleton.n_channels)
    root, bones = mapping.unity_poses(values)
    one_root, one_bones = mapping.unity_pose(values)
    np.testing.assert_allclose(one_root, root[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(one_bones, bones[0], rtol=0, atol=1e-12)


def test_the_one_frame_path_matches_on_every_demo_frame() -> None:
    from axisbridge.data import demo_path
    from axisbridge.formats.bvh import read_bvh

    take = read_bvh(demo_path())
    mapping = VmcMapping.from_skeleton(take.skeleton)
    root, bones = mapping.unity_poses(take.motion)
    for f in range(take.n_frames):
        one_root, one_bones = mapping.unity_pose(take.motion[f])
        np.testing.assert_allclose(one_root, root[f], rtol=0, atol=1e-12)
        np.testing.assert_allclose(one_bones, bones[f], rtol=0, atol=1e-12)


def test_elbow_bent_90_degrees_forward_gives_the_unity_quaternion() -> None:
    v = tpose()
    set_rotation(v, SKELETON, "RightForeArm", Y=90.0)  # BVH: forearm (-X) swings to +Z, the face direction
    set_rotation(v, SKELETON, "LeftForeArm", Y=-90.0)  # left forearm (+X) to +Z
    mapping = VmcMapping.from_skeleton(SKELETON)
    _root, bones = mapping.unity_poses(v)
    right = bones[0, mapping.names.index("RightLowerArm"), 3:]
    left = bones[0, mapping.names.index("LeftLowerArm"), 3:]
    # Unity (left-handed): Quaternion.AngleAxis(-90, Vector3.up) turns +X (the right arm) to +Z (forward)
    np.testing.assert_allclose(right, [0, -H, 0, H], atol=1e-12)
    np.testing.assert_allclose(left, [0, H, 0, H], atol=1e-12)
    # Unity's quaternion -> matrix is the usual formula: check the forearm really points forward
    np.testing.assert_allclose(Rotation.from_quat(right).apply([1, 0, 0]), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(left).apply([-1, 0, 0]), [0, 0, 1], atol=1e-12)


def test_quaternion_mirror_is_m_r_m() -> None:
    q_xyzw = Rotation.random(20, random_state=4).as_quat()
    q = np.concatenate((q_xyzw[:, 3:], q_xyzw[:, :3]), axis=1)  # s, x, y, z
    r_unity = Rotation.from_quat(bvh_to_unity_quat(q)).as_matrix()
    r_bvh = Rotation.from_quat(q_xyzw).as_matrix()
    np.testing.assert_allclose(r_unity, MIRROR @ r_bvh @ MIRROR, atol=1e-12)


@pytest.mark.parametrize("upper_chest", [True, False])
def test_unity_hierarchy_rebuilds_the_mirrored_fk_pose(upper_chest: bool) -> None:
    """Composing the VMC local poses down the Unity hierarchy gives the BVH global pose, mirrored."""
    rng = np.random.default_rng(7)
    motion = np.stack([random_pose(rng) for _ in range(4)])
    mapping = VmcMapping.from_skeleton(SKELETON, upper_chest)
    root, bones = mapping.unity_poses(motion)
    pos, quat = forward_kinematics(SKELETON, motion)
    index = {j: b for b, j in enumerate(mapping.joints)}
    for f in range(motion.shape[0]):
        world_r: dict[int, np.ndarray] = {}
        world_p: dict[int, np.ndarray] = {}
        for b, j in enumerate(mapping.joints):
            local_r = Rotation.from_quat(bones[f, b, 3:]).as_matrix()
            p = SKELETON.parents[j]
            while p >= 0 and p not in index:
                p = SKELETON.parents[p]
            if p < 0:  # Hips: under the VMC root
                world_r[b] = Rotation.from_quat(root[f, 3:]).as_matrix() @ local_r
                world_p[b] = root[f, :3] + bones[f, b, :3]
            else:
                pb = index[p]
                world_r[b] = world_r[pb] @ local_r
                world_p[b] = world_p[pb] + world_r[pb] @ bones[f, b, :3]
            expected_r = MIRROR @ Rotation.from_quat(np.roll(quat[f, j], -1)).as_matrix() @ MIRROR
            np.testing.assert_allclose(world_r[b], expected_r, atol=1e-9)
            np.testing.assert_allclose(world_p[b], MIRROR @ pos[f, j] / 100.0, atol=1e-9)


# ------------------------------------------------------------------- sink
class Receiver:
    """A python-osc asyncio UDP server on a free loopback port that keeps every message."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, list[Any]]] = []
        self.dispatcher = Dispatcher(strict_timing=False)
        self.dispatcher.set_default_handler(lambda address, *args: self.messages.append((address, list(args))))
        self.transport: asyncio.DatagramTransport | None = None
        self.port = 0

    async def __aenter__(self) -> Receiver:
        server = AsyncIOOSCUDPServer(("127.0.0.1", 0), self.dispatcher, asyncio.get_running_loop())
        self.transport, _protocol = await server.create_serve_endpoint()
        self.port = self.transport.get_extra_info("sockname")[1]
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self.transport is not None
        self.transport.close()

    async def wait_for(self, predicate: Callable[[list[tuple[str, list[Any]]]], bool], timeout: float = 10.0) -> None:
        deadline = asyncio.get_running_loop().time() + timeout
        while not predicate(self.messages):
            if asyncio.get_running_loop().time() > deadline:
                raise AssertionError(f"timed out; received {len(self.messages)} messages")
            await asyncio.sleep(0.01)


def frame_of(values: np.ndarray, n: int = 0, actor: str = "demo", skeleton: Skeleton = SKELETON) -> Frame:
    return Frame(actor, skeleton, n, n / 60.0, 0, values=values, calc=None)


def count(messages: list[tuple[str, list[Any]]], address: str) -> int:
    return sum(1 for a, _ in messages if a == address)


async def test_vmc_sink_delivers_a_full_frame_to_a_python_osc_server() -> None:
    rng = np.random.default_rng(11)
    values = random_pose(rng)
    async with Receiver() as rx:
        sink = sink_from_uri(f"osc://127.0.0.1:{rx.port}?profile=vmc")
        assert isinstance(sink, OscSink)
        await sink.start()
        try:
            await sink.publish(Publication([], None))  # a status tick: ignored
            await sink.publish(Publication([], frame_of(values)))
            await rx.wait_for(lambda m: count(m, "/VMC/Ext/T") >= 1)
        finally:
            await sink.stop()
    msgs = rx.messages
    mapping = VmcMapping.from_skeleton(SKELETON)
    roots = [a for addr, a in msgs if addr == "/VMC/Ext/Root/Pos"]
    bones = {a[0]: a[1:] for addr, a in msgs if addr == "/VMC/Ext/Bone/Pos"}
    assert len(roots) == 1 and roots[0][0] == "root" and len(roots[0]) == 8
    assert set(bones) == set(mapping.names)
    for args in bones.values():
        assert len(args) == 7 and np.all(np.isfinite(args))
        assert np.linalg.norm(args[3:]) == pytest.approx(1.0, abs=1e-5)
    assert [a for addr, a in msgs if addr == "/VMC/Ext/OK"] == [[1]]
    t = [a for addr, a in msgs if addr == "/VMC/Ext/T"]
    assert len(t) == 1 and t[0][0] >= 0.0
    assert [addr for addr, _ in msgs][-2:] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
    root, expected = mapping.unity_poses(values)
    np.testing.assert_allclose(roots[0][1:], root[0], atol=1e-5)
    for b, name in enumerate(mapping.names):
        np.testing.assert_allclose(bones[name], expected[0, b], atol=1e-5)
    assert sink.stats()["frames"] == 1 and sink.stats()["send_errors"] == 0


async def test_native_profile_sends_global_poses_in_metres_and_bvh_axes() -> None:
    rng = np.random.default_rng(12)
    values = random_pose(rng)
    async with Receiver() as rx:
        sink = OscSink.from_options({"host": "127.0.0.1", "port": rx.port, "profile": "native"})
        await sink.start()
        try:
            await sink.publish(Publication([], frame_of(values, actor="dancer one")))
            await rx.wait_for(lambda m: len(m) >= SKELETON.n_joints)
        finally:
            await sink.stop()
    got = dict(rx.messages)
    assert len(got) == SKELETON.n_joints
    pos, quat = forward_kinematics(SKELETON, values[None])
    for j, name in enumerate(SKELETON.joints):
        args = got[f"/axisbridge/dancer_one/{name}"]
        np.testing.assert_allclose(args[:3], pos[0, j] / 100.0, atol=1e-5)
        np.testing.assert_allclose(args[3:], quat[0, j], atol=1e-6)  # qw first


async def test_datagrams_stay_within_max_datagram_on_the_wire_and_reach_every_target() -> None:
    receivers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for r in receivers:
            r.bind(("127.0.0.1", 0))
            r.settimeout(10.0)
        ports = [r.getsockname()[1] for r in receivers]
        sink = OscSink.from_options({"targets": [f"127.0.0.1:{p}" for p in ports], "max_datagram": 512})
        await sink.start()
        try:
            await sink.publish(Publication([], frame_of(tpose())))
        finally:
            await sink.stop()
        n = sink.stats()["datagrams"] // 2
        assert n >= 9  # ~4.4 kB of VMC in 512-byte datagrams
        for r in receivers:
            addresses = []
            for _ in range(n):
                dgram = r.recv(65536)
                assert len(dgram) <= 512
                addresses += [m.address for m in OscBundle(dgram)]
            assert addresses.count("/VMC/Ext/Bone/Pos") == 50 and addresses[-1] == "/VMC/Ext/T"
    finally:
        for r in receivers:
            r.close()


async def test_send_errors_are_counted_not_raised_and_other_targets_still_get_frames() -> None:
    async with Receiver() as rx:
        # broadcast without SO_BROADCAST: the kernel refuses every sendto (EACCES), nothing leaves the host
        sink = OscSink.from_options({"targets": ["255.255.255.255:39539", f"127.0.0.1:{rx.port}"]})
        await sink.start()
        try:
            for i in range(3):
                await sink.publish(Publication([], frame_of(tpose(), n=i)))
            await rx.wait_for(lambda m: count(m, "/VMC/Ext/T") >= 3)
        finally:
            await sink.stop()
    stats = sink.stats()
    assert stats["send_errors"] >= 3 and stats["frames"] == 3


async def test_bad_frames_are_skipped_and_counted() -> None:
    async with Receiver() as rx:
        sink = OscSink.from_options({"port": rx.port, "profile": "native", "max_datagram": 128})
        await sink.start()
        try:
            await sink.publish(Publication([], frame_of(None)))  # type: ignore[arg-type]
            nan = tpose()
            nan[5] = np.nan
            await sink.publish(Publication([], frame_of(nan)))
            await sink.publish(Publication([], frame_of(tpose(), actor="a" * 120)))  # address > 128 bytes
            await sink.publish(Publication([], frame_of(tpose(), actor="ok")))
            await rx.wait_for(lambda m: len(m) >= SKELETON.n_joints)
        finally:
            await sink.stop()
    assert sink.stats()["skipped_frames"] == 3 and sink.stats()["frames"] == 1


async def test_vmc_sends_one_actor() -> None:
    async with Receiver() as rx:
        sink = OscSink.from_options({"port": rx.port, "actor": "b"})
        await sink.start()
        try:
            await sink.publish(Publication([], frame_of(tpose(), actor="a")))
            await sink.publish(Publication([], frame_of(tpose(), actor="b")))
            await rx.wait_for(lambda m: count(m, "/VMC/Ext/T") >= 1)
        finally:
            await sink.stop()
    assert sink.stats()["other_actor_frames"] == 1 and sink.stats()["frames"] == 1


def test_options_from_uri_and_config() -> None:
    sink = sink_from_uri("osc://127.0.0.1:9001?profile=native&max_datagram=600")
    assert isinstance(sink, OscSink)
    assert sink.destinations == [("127.0.0.1", 9001)] and sink.profile == "native" and sink.max_datagram == 600
    default = OscSink.from_options({})
    assert isinstance(default, OscSink) and default.destinations == [("127.0.0.1", 39539)]
    both = OscSink.from_options({"host": "127.0.0.1", "port": 9000, "targets": ["localhost:9002", "[::1]:9003"]})
    assert isinstance(both, OscSink)
    assert both.destinations == [("127.0.0.1", 9000), ("localhost", 9002), ("::1", 9003)]
    with pytest.raises(ConfigError, match="profile"):
        sink_from_uri("osc://127.0.0.1:9001?profile=midi")
    with pytest.raises(ConfigError, match="max_datagram"):
        sink_from_uri("osc://127.0.0.1:9001?max_datagram=12")
    with pytest.raises(ConfigError, match="targets"):
        OscSink.from_options({"targets": ["127.0.0.1:notaport"]})
    with pytest.raises(ConfigError, match="colour"):
        OscSink.from_options({"colour": "red"})


def test_vmc_encoder_output_is_one_vmc_frame() -> None:
    elements = VmcEncoder(VmcMapping.from_skeleton(SKELETON)).encode(tpose(), 2.5)
    msgs = [OscMessage(e[4:]) for e in elements]
    assert msgs[0].address == "/VMC/Ext/Root/Pos" and msgs[-1].params == [2.5]
    assert all(int.from_bytes(e[:4], "big") == len(e) - 4 for e in elements)


class _ListSource(Source):
    """A source yielding a fixed list of BVH frames (the real hub runs it; nothing is mocked)."""

    def __init__(self, frames: list[np.ndarray]) -> None:
        super().__init__()
        self._values = frames

    async def frames(self) -> AsyncIterator[Frame]:
        self.state = SourceState.STREAMING
        for i, v in enumerate(self._values):
            yield Frame.now("demo", SKELETON, i, i / 60.0, values=v)
            await asyncio.sleep(0.005)
        self.state = SourceState.FINISHED


async def test_hub_feeds_the_osc_sink_end_to_end() -> None:
    rng = np.random.default_rng(21)
    poses = [random_pose(rng) for _ in range(5)]
    async with Receiver() as rx:
        sink = OscSink.from_options({"port": rx.port})
        hub = Hub([_ListSource(poses)], [sink], drain_timeout=5.0)
        await asyncio.wait_for(hub.run(), timeout=30)
        await rx.wait_for(lambda m: count(m, "/VMC/Ext/T") >= sink.stats()["frames"] >= 1)
    mapping = VmcMapping.from_skeleton(SKELETON)
    _root, expected = mapping.unity_poses(poses[-1])
    last = {a[0]: a[1:] for addr, a in rx.messages[-(mapping.n_bones + 3) :] if addr == "/VMC/Ext/Bone/Pos"}
    for b, name in enumerate(mapping.names):
        np.testing.assert_allclose(last[name], expected[0, b], atol=1e-5)

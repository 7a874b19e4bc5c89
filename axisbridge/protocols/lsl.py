"""Lab Streaming Layer stream layouts and the clock mapping of the ``lsl:`` sink (docs/lsl.md).

Nothing here imports pylsl: a :class:`StreamLayout` is plain data (name,
type, source_id, rate, channel labels / types / units and the XML
description as a tree of :data:`Node`), which the sink copies into a
``pylsl.StreamInfo``. Two kinds per actor:

* ``bvh``: one float32 channel per BVH channel, in skeleton channel order,
  exactly a BVH MOTION line: positions cm, rotations degrees, labels
  ``<joint>.<channel>`` (``Hips.Yrotation``).
* ``calc``: per calc bone, in calc order, 16 channels ``X.x X.y X.z`` (m,
  north-east-down), ``V.x V.y V.z`` (m/s, north-east-down), ``Q.s Q.x Q.y
  Q.z`` (unit quaternion, global BVH axes), ``A.x A.y A.z`` (g, gravity
  included, sensor axes), ``W.x W.y W.z`` (rad/s, sensor axes), labelled
  ``<bone>.<quantity>.<component>``; then ``contact.left``,
  ``contact.right`` (0..1).

The description follows the XDF MoCap meta-data convention: ``desc/channels``
(one ``channel`` with ``label``, ``object``, ``type``, ``unit`` per channel),
``desc/setup`` (the actor, axes, rotation order, frame time and the skeleton
as ``objects/object``: label, class ``Joint``, index, parent, offset in cm,
BVH channels, End Site) and ``desc/acquisition`` (manufacturer, model,
software). Every element holds text or children, never both.

:class:`StampClock` maps a frame's ``stamp_ns`` (``time.time_ns()`` when the
hub received it) onto LSL's clock.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from axisbridge._version import __version__
from axisbridge.errors import SkeletonMismatchError
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton

__all__ = [
    "KINDS",
    "STREAM_TYPE",
    "Channel",
    "Node",
    "StreamLayout",
    "bvh_layout",
    "calc_layout",
    "calc_sample",
    "StampClock",
]

KINDS = ("bvh", "calc")
"""The stream kinds, one outlet per actor and kind."""

STREAM_TYPE = "MoCap"
"""The XDF content type of every stream."""

Node = tuple[str, "str | tuple[Node, ...]"]
"""An XML element: (tag, text) or (tag, children)."""

CALC_QUANTITIES: tuple[tuple[str, tuple[str, ...], tuple[str, ...], str], ...] = (
    ("X", ("x", "y", "z"), ("PositionX", "PositionY", "PositionZ"), "meters"),
    ("V", ("x", "y", "z"), ("VelocityX", "VelocityY", "VelocityZ"), "meters/second"),
    ("Q", ("s", "x", "y", "z"), ("OrientationA", "OrientationB", "OrientationC", "OrientationD"), "normalized"),
    ("A", ("x", "y", "z"), ("AccelerationX", "AccelerationY", "AccelerationZ"), "g"),
    ("W", ("x", "y", "z"), ("AngularVelocityX", "AngularVelocityY", "AngularVelocityZ"), "radians/second"),
)
"""Per calc quantity in channel order: name, components, channel types, unit (16 channels a bone)."""

CALC_CHANNELS_PER_BONE = sum(len(c) for _q, c, _t, _u in CALC_QUANTITIES)

#: BVH channel -> (XDF MoCap channel type, unit). Rotations about X (the T-pose's left), Y (up) and Z (forward)
#: are pitch, heading and roll.
BVH_CHANNEL_TYPES: dict[str, tuple[str, str]] = {
    "Xposition": ("PositionX", "centimeters"),
    "Yposition": ("PositionY", "centimeters"),
    "Zposition": ("PositionZ", "centimeters"),
    "Xrotation": ("OrientationP", "degrees"),
    "Yrotation": ("OrientationH", "degrees"),
    "Zrotation": ("OrientationR", "degrees"),
}

_AXES = {
    "bvh": "BVH: X north, Y up, Z east (right-handed); root position and rotation global, every other joint relative to its parent",
    "calc": "X, V: north, east, down (origin the hip at the first frame); Q: global BVH axes (X north, Y up, Z east); "
    "A, W: the sensor module's axes",
}


@dataclass(frozen=True)
class Channel:
    """One channel of a stream: its label, the joint or bone it belongs to, its XDF MoCap type and unit."""

    label: str
    object: str
    type: str
    unit: str

    def node(self) -> Node:
        return ("channel", (("label", self.label), ("object", self.object), ("type", self.type), ("unit", self.unit)))


@dataclass(frozen=True)
class StreamLayout:
    """Everything an outlet of one actor and kind is made from.

    ``name`` is ``"<prefix> <actor> <kind>"``; ``source_id`` is
    ``"<prefix>@<hub>/<actor>/<kind>/<layout>"`` where ``layout`` is 8 hex
    digits of a hash of the channels and the description, so a hub started
    again with the same skeleton offers the same stream (LabRecorder picks
    it up again) and a changed skeleton is a new stream. ``rate`` is the
    nominal rate in Hz (0: irregular).
    """

    kind: str
    actor: str
    name: str
    source_id: str
    rate: float
    channels: tuple[Channel, ...]
    desc: tuple[Node, ...]

    @property
    def channel_count(self) -> int:
        return len(self.channels)

    @property
    def labels(self) -> list[str]:
        return [c.label for c in self.channels]


_NOT_XML = {c: "\ufffd" for c in range(0x20) if c not in (0x09, 0x0A)} | {0xFFFE: "\ufffd", 0xFFFF: "\ufffd"}


def xml_text(text: str) -> str:
    """``text`` with the characters XML 1.0 cannot hold (controls, NUL, lone surrogates) as U+FFFD; CR too (a reader makes it LF).

    Actor and joint names come from the network and from files; a stream
    description must stay readable XML whatever they hold.
    """
    if text.isprintable():  # no control character, surrogate or non-character: the common case, kept as it is
        return text
    out = text.translate(_NOT_XML)
    if any(0xD800 <= ord(c) <= 0xDFFF for c in out):
        out = "".join("\ufffd" if 0xD800 <= ord(c) <= 0xDFFF else c for c in out)
    return out


def _clean(node: Node) -> Node:
    tag, body = node
    return (tag, xml_text(body)) if isinstance(body, str) else (tag, tuple(_clean(n) for n in body))


def _num(x: float) -> str:
    """A number as XML text: the shortest repr that reads back to the same float."""
    return repr(float(x))


def _xyz(tag: str, v: np.ndarray) -> Node:
    return (tag, tuple((axis, _num(c)) for axis, c in zip("XYZ", v)))


def skeleton_objects(skeleton: Skeleton) -> Node:
    """``objects``: one ``object`` per joint, BVH order, with its parent, offset (cm), channels and End Site."""
    objects: list[Node] = []
    for i, joint in enumerate(skeleton.joints):
        p = skeleton.parents[i]
        children: list[Node] = [
            ("label", joint),
            ("class", "Joint"),
            ("index", str(i)),
            ("parent", skeleton.joints[p] if p >= 0 else ""),
            ("parent_index", str(p)),
            _xyz("offset", skeleton.offsets[i]),
            ("channels", " ".join(skeleton.channels[i])),
        ]
        end = skeleton.end_sites.get(joint)
        if end is not None:
            children.append(_xyz("end_site", end))
        objects.append(("object", tuple(children)))
    return ("objects", tuple(objects))


def _setup(kind: str, actor: str, skeleton: Skeleton, frame_time: float, bones: Sequence[str] = ()) -> Node:
    children: list[Node] = [
        ("name", actor),
        ("axes", _AXES[kind]),
        ("rotation_order", skeleton.rotation_order),
        ("frame_time", _num(frame_time)),
        ("offset_unit", "centimeters"),
    ]
    if bones:
        children.append(("calc_bones", " ".join(bones)))
    children.append(skeleton_objects(skeleton))
    return ("setup", tuple(children))


def _acquisition(manufacturer: str, model: str) -> Node:
    return (
        "acquisition",
        (
            ("manufacturer", manufacturer),
            ("model", model),
            ("application", "axisbridge"),
            ("version", __version__),
            ("compensated_lag", "0"),
        ),
    )


def _layout_hash(kind: str, channels: Sequence[Channel], desc: Sequence[Node], rate: float) -> str:
    h = hashlib.sha1(kind.encode())
    h.update(repr((rate, [(c.label, c.type, c.unit) for c in channels], desc)).encode())
    return h.hexdigest()[:8]


def _layout(
    kind: str,
    actor: str,
    channels: list[Channel],
    setup: Node,
    frame_time: float,
    prefix: str,
    hub: str,
    manufacturer: str,
    model: str,
) -> StreamLayout:
    rate = 1.0 / frame_time if frame_time > 0 else 0.0
    channels = [Channel(xml_text(c.label), xml_text(c.object), c.type, c.unit) for c in channels]
    channel_nodes: Node = ("channels", tuple(c.node() for c in channels))
    setup, acquisition = _clean(setup), _clean(_acquisition(manufacturer, model))
    desc = (channel_nodes, setup, acquisition)
    # the software version is left out of the hash: an upgraded hub still resumes the same stream
    digest = _layout_hash(kind, channels, (channel_nodes, setup), rate)
    return StreamLayout(
        kind=kind,
        actor=actor,
        name=xml_text(f"{prefix} {actor} {kind}"),
        source_id=xml_text(f"{prefix}@{hub}/{actor}/{kind}/{digest}"),
        rate=rate,
        channels=tuple(channels),
        desc=desc,
    )


def bvh_layout(
    actor: str,
    skeleton: Skeleton,
    frame_time: float,
    prefix: str = "axisbridge",
    hub: str = "",
    manufacturer: str = "Noitom",
    model: str = "Perception Neuron",
) -> StreamLayout:
    """The ``bvh`` stream of ``actor``: one channel per BVH channel (cm, degrees), skeleton channel order."""
    channels = [
        Channel(f"{joint}.{ch}", joint, *BVH_CHANNEL_TYPES[ch]) for joint, chans in zip(skeleton.joints, skeleton.channels) for ch in chans
    ]
    return _layout("bvh", actor, channels, _setup("bvh", actor, skeleton, frame_time), frame_time, prefix, hub, manufacturer, model)


def calc_layout(
    actor: str,
    skeleton: Skeleton,
    bones: Sequence[str],
    frame_time: float,
    prefix: str = "axisbridge",
    hub: str = "",
    manufacturer: str = "Noitom",
    model: str = "Perception Neuron",
) -> StreamLayout:
    """The ``calc`` stream of ``actor``: 16 channels per bone in calc order (X V Q A W), then the two foot contacts."""
    channels = [
        Channel(f"{bone}.{q}.{comp}", bone, kind, unit)
        for bone in bones
        for q, comps, kinds, unit in CALC_QUANTITIES
        for comp, kind in zip(comps, kinds)
    ]
    channels += [
        Channel("contact.left", "LeftFoot", "Contact", "normalized"),
        Channel("contact.right", "RightFoot", "Contact", "normalized"),
    ]
    setup = _setup("calc", actor, skeleton, frame_time, tuple(bones))
    return _layout("calc", actor, channels, setup, frame_time, prefix, hub, manufacturer, model)


def calc_sample(calc: CalcData, out: np.ndarray) -> np.ndarray:
    """Write frame 0 of ``calc`` into ``out`` ((1, bones * 16 + 2) float32, :func:`calc_layout` order) and return it."""
    n = calc.n_bones
    if out.shape != (1, n * CALC_CHANNELS_PER_BONE + 2):
        raise SkeletonMismatchError(f"calc of {n} bones does not fit a calc stream of {out.shape[-1]} channels")
    rows = out[0, : n * CALC_CHANNELS_PER_BONE].reshape(n, CALC_CHANNELS_PER_BONE)
    rows[:, 0:3] = calc.X[0]
    rows[:, 3:6] = calc.V[0]
    rows[:, 6:10] = calc.Q[0]
    rows[:, 10:13] = calc.A[0]
    rows[:, 13:16] = calc.W[0]
    out[0, -2:] = calc.contact[0]
    return out


class StampClock:
    """Maps ``stamp_ns`` (``time.time_ns()`` when the hub received a frame) onto LSL's clock (``pylsl.local_clock()``, s).

    ``t_lsl = lsl_ref + (stamp_ns - wall_ref_ns) * 1e-9`` with a reference
    pair (``wall_ref_ns``, ``lsl_ref``) read back to back from
    ``time.time_ns()`` and the LSL clock (the closest of a few reads), so a
    frame's LSL time is the moment the hub received it and the step between
    two frames' times is the step between their ``stamp_ns``, to the ns.

    The reference is read again when the wall clock moves against LSL's:
    at most every ``check_every`` seconds of pushes it is compared with a
    fresh pair and replaced when they differ by more than ``tolerance``
    (a wall clock set or slewed). A stamp that maps more than ``tolerance``
    after now or more than ``max_lag`` before now is no recent wall time
    (a replayed recording keeps its recorded stamps; the wall clock jumped):
    the reference is then a fresh pair when the stamp lies within ``max_lag``
    of the wall clock, else that frame itself (``stamp_ns``, now: *anchored*),
    which keeps the recorded steps between frames while they stay within
    ``max_lag`` of now either way (a replay at another speed than 1 is
    anchored again when it drifts that far). Each new reference counts in
    :attr:`rebased`. Callers keep each stream's times from decreasing.
    """

    def __init__(
        self,
        lsl_clock: Callable[[], float],
        wall_ns: Callable[[], int] = time.time_ns,
        max_lag: float = 2.0,
        tolerance: float = 1e-3,
        check_every: float = 1.0,
    ) -> None:
        self._lsl, self._wall = lsl_clock, wall_ns
        self.max_lag, self.tolerance, self.check_every = max_lag, tolerance, check_every
        self.wall_ref_ns, self.lsl_ref = self.pair()
        self._checked = self.lsl_ref
        #: True while the reference is a replayed frame rather than a clock pair
        self.anchored = False
        self.rebased = 0

    def pair(self) -> tuple[int, float]:
        """(wall ns, LSL s) read together: of three reads, the one whose two wall reads bracket the LSL read tightest."""
        best: tuple[int, int, float] | None = None
        for _ in range(3):
            w0 = self._wall()
            t = self._lsl()
            w1 = self._wall()
            if best is None or w1 - w0 < best[0]:
                best = (w1 - w0, (w0 + w1) // 2, t)
        assert best is not None
        return best[1], best[2]

    def _map(self, stamp_ns: int) -> float:
        return self.lsl_ref + (stamp_ns - self.wall_ref_ns) * 1e-9

    def to_lsl(self, stamp_ns: int) -> float:
        """The LSL time of a frame stamped ``stamp_ns``."""
        now = self._lsl()
        if not self.anchored and now - self._checked >= self.check_every:
            self._checked = now
            wall, lsl = self.pair()
            if abs((lsl - self.lsl_ref) - (wall - self.wall_ref_ns) * 1e-9) > self.tolerance:
                self.wall_ref_ns, self.lsl_ref = wall, lsl
                self.rebased += 1
        t = self._map(stamp_ns)
        ahead = self.max_lag if self.anchored else self.tolerance  # a replay may run ahead of its recorded pace a while
        if t - now > ahead or now - t > self.max_lag:
            wall, lsl = self.pair()
            if abs(stamp_ns - wall) * 1e-9 <= self.max_lag:
                self.wall_ref_ns, self.lsl_ref, self.anchored = wall, lsl, False
            else:
                self.wall_ref_ns, self.lsl_ref, self.anchored = stamp_ns, now, True
            self._checked = now
            self.rebased += 1
            t = self._map(stamp_ns)
        return t

"""The skeleton: a BVH hierarchy held as data.

A :class:`Skeleton` lists joints in BVH (depth-first) order with their parent
index (-1 for the root), their OFFSET (cm, in the parent's frame, BVH axes:
X north, Y up, Z east), their CHANNELS, and End Sites. Nothing about a
particular rig is hard-coded here: the Axis Neuron template of SPEC section 3
is just one instance (:mod:`axisbridge.model.presets`).

Rotation channels are read left to right: ``Yrotation Xrotation Zrotation``
means ``R = Ry(y) @ Rx(x) @ Rz(z)`` acting on column vectors. Position
channels *replace* the offset on the axes they name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from axisbridge.errors import SkeletonMismatchError

__all__ = ["Skeleton", "ROTATION_CHANNELS", "POSITION_CHANNELS", "CHANNEL_NAMES"]

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
CHANNEL_NAMES = frozenset(ROTATION_CHANNELS + POSITION_CHANNELS)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in BVH order.

    Attributes:
        joints: joint names, parents before children (BVH order).
        parents: parent index per joint, -1 for the root(s).
        offsets: (joints, 3) float64, cm, in the parent's frame.
        channels: per joint, its BVH channel names in file order.
        end_sites: joint name -> End Site offset (cm) for joints that end in one.
        name: the avatar / actor name, when known.
    """

    joints: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: Mapping[str, np.ndarray] = field(default_factory=dict)
    name: str = ""

    def __post_init__(self) -> None:
        joints = tuple(self.joints)
        parents = tuple(int(p) for p in self.parents)
        channels = tuple(tuple(c) for c in self.channels)
        offsets = np.array(self.offsets, dtype=np.float64).reshape(-1, 3)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "channels", channels)
        offsets.setflags(write=False)
        object.__setattr__(self, "offsets", offsets)
        ends = {str(k): np.array(v, dtype=np.float64).reshape(3) for k, v in dict(self.end_sites).items()}
        object.__setattr__(self, "end_sites", ends)
        n = len(joints)
        if not (len(parents) == len(channels) == offsets.shape[0] == n):
            raise SkeletonMismatchError(
                f"skeleton sizes disagree: {n} joints, {len(parents)} parents, {offsets.shape[0]} offsets, {len(channels)} channel lists"
            )
        if len(set(joints)) != n:
            seen: set[str] = set()
            dup = next(j for j in joints if j in seen or seen.add(j))  # type: ignore[func-returns-value]
            raise SkeletonMismatchError(f"duplicate joint name {dup!r}")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise SkeletonMismatchError(f"joint {joints[i]!r}: parent index {p} must precede it (BVH order)")
        for j, chans in zip(joints, channels):
            bad = [c for c in chans if c not in CHANNEL_NAMES]
            if bad:
                raise SkeletonMismatchError(f"joint {j!r}: unknown channel {bad[0]!r}")
            if len(set(chans)) != len(chans):
                raise SkeletonMismatchError(f"joint {j!r}: repeated channel in {chans}")
        for k in ends:
            if k not in joints:
                raise SkeletonMismatchError(f"End Site under unknown joint {k!r}")

    # ------------------------------------------------------------------ sizes
    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @cached_property
    def channel_starts(self) -> np.ndarray:
        """Index of each joint's first channel in a MOTION row; length joints + 1."""
        counts = [len(c) for c in self.channels]
        return np.concatenate([[0], np.cumsum(counts)]).astype(np.intp)

    @property
    def n_channels(self) -> int:
        return int(self.channel_starts[-1])

    @cached_property
    def channel_names(self) -> tuple[str, ...]:
        """``<joint>.<channel>`` for every MOTION column (the CSV header)."""
        return tuple(f"{j}.{c}" for j, chans in zip(self.joints, self.channels) for c in chans)

    def index(self, joint: str) -> int:
        """Index of ``joint``; raises :class:`KeyError` naming the known joints."""
        try:
            return self._index[joint]
        except KeyError:
            raise KeyError(f"no joint {joint!r} in skeleton (joints: {', '.join(self.joints[:8])}...)") from None

    @cached_property
    def _index(self) -> dict[str, int]:
        return {j: i for i, j in enumerate(self.joints)}

    @cached_property
    def children(self) -> tuple[tuple[int, ...], ...]:
        kids: list[list[int]] = [[] for _ in self.joints]
        for i, p in enumerate(self.parents):
            if p >= 0:
                kids[p].append(i)
        return tuple(tuple(k) for k in kids)

    # -------------------------------------------------------------- rotations
    @cached_property
    def joint_rotation_orders(self) -> tuple[str, ...]:
        """Per joint, its rotation channel axes in file order (e.g. ``"YXZ"``; ``""`` if none)."""
        return tuple("".join(c[0] for c in chans if c.endswith("rotation")) for chans in self.channels)

    @property
    def rotation_order(self) -> str:
        """The rotation order shared by the joints (the root's when they differ)."""
        orders = [o for o in self.joint_rotation_orders if o]
        return orders[0] if orders else "YXZ"

    @cached_property
    def rotation_columns(self) -> np.ndarray:
        """(joints, 3) MOTION column of each rotation channel in the joint's order; -1 where absent."""
        cols = -np.ones((self.n_joints, 3), dtype=np.intp)
        for j, chans in enumerate(self.channels):
            k = 0
            for c_i, c in enumerate(chans):
                if c.endswith("rotation"):
                    cols[j, k] = self.channel_starts[j] + c_i
                    k += 1
        return cols

    @cached_property
    def position_columns(self) -> np.ndarray:
        """(joints, 3) MOTION column of the X/Y/Z position channel per joint; -1 where absent."""
        cols = -np.ones((self.n_joints, 3), dtype=np.intp)
        for j, chans in enumerate(self.channels):
            for c_i, c in enumerate(chans):
                if c.endswith("position"):
                    cols[j, "XYZ".index(c[0])] = self.channel_starts[j] + c_i
        return cols

    # ------------------------------------------------------------- variants
    def with_channels(self, channels: Sequence[Sequence[str]]) -> Skeleton:
        """The same hierarchy with other channel lists."""
        return Skeleton(self.joints, self.parents, self.offsets, tuple(tuple(c) for c in channels), self.end_sites, self.name)

    def with_name(self, name: str) -> Skeleton:
        return Skeleton(self.joints, self.parents, self.offsets, self.channels, self.end_sites, name)

    def with_rotation_order(self, order: str) -> Skeleton:
        """The same hierarchy with every joint's rotation channels in ``order`` (e.g. ``"ZXY"``)."""
        order = order.upper()
        if sorted(order) != ["X", "Y", "Z"]:
            raise ValueError(f"rotation order must be a permutation of XYZ, got {order!r}")
        rot = tuple(f"{a}rotation" for a in order)
        new = [
            tuple(c for c in chans if c.endswith("position")) + (rot if any(c.endswith("rotation") for c in chans) else ())
            for chans in self.channels
        ]
        return self.with_channels(new)

    def same_layout(self, other: Skeleton) -> bool:
        """True if both have the same joints, parents and channels (offsets may differ)."""
        return self.joints == other.joints and self.parents == other.parents and self.channels == other.channels

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Skeleton):
            return NotImplemented
        return (
            self.same_layout(other)
            and np.array_equal(self.offsets, other.offsets)
            and self.end_sites.keys() == other.end_sites.keys()
            and all(np.array_equal(v, other.end_sites[k]) for k, v in self.end_sites.items())
        )

    __hash__ = object.__hash__

    def __repr__(self) -> str:
        return f"Skeleton({self.name or 'unnamed'!s}, {self.n_joints} joints, {self.n_channels} channels, {self.rotation_order})"

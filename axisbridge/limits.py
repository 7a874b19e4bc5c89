"""Bounds on the sizes that files and packets announce.

Every decoder checks a count read from its input against these bounds
before it allocates anything for it, so that a few hostile bytes cannot make
the hub build a huge array or loop for minutes. The bounds are far above
any real take: the Axis Neuron skeleton has 59 joints (SPEC section 3).
"""

from __future__ import annotations

__all__ = ["MAX_JOINTS", "MAX_CHANNELS_PER_JOINT", "MAX_AVATAR_INDEX", "MAX_ACTORS"]

MAX_JOINTS = 4096
"""Most joints a skeleton may have (BVH file, ``skeleton/`` payload); also the most calc bones (every joint a bone)."""

MAX_CHANNELS_PER_JOINT = 6
"""BVH channels per joint: 3 positions and 3 rotations at most."""

MAX_AVATAR_INDEX = 0xFFFFFFFF
"""Largest Axis Neuron avatar index: AvatarIndex is a u32 in the binary header (SPEC section 6)."""

MAX_ACTORS = 1024
"""Most actors a :class:`~axisbridge.protocols.regroup.FrameAssembler` keeps state for."""

"""Calc data: per-segment X V Q A W and foot contact (SPEC sections 1, 5).

Units and axes: X (m, N-E-D, origin = hip at the first frame), V (m/s,
N-E-D), Q (global BVH axes, Hamilton s, x, y, z), A (g, gravity included,
sensor axes), W (rad/s, sensor axes), contact (left, right) 0..1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from axisbridge.errors import SkeletonMismatchError

__all__ = ["CalcData", "DEFAULT_CALC_FRAME_TIME"]

DEFAULT_CALC_FRAME_TIME = 1.0 / 120.0
"""Calc files store no rate (SPEC section 5); 120 Hz is the documented default."""


@dataclass(eq=False)
class CalcData:
    """Calc frames: per-segment kinematics in the layout of SPEC section 5.

    Attributes:
        bones: bone names in calc order.
        X, V: (frames, bones, 3) m and m/s, N-E-D, origin = hip at the first frame.
        Q: (frames, bones, 4) unit quaternions s, x, y, z in global BVH axes.
        A: (frames, bones, 3) g, gravity included, sensor module axes.
        W: (frames, bones, 3) rad/s, sensor module axes.
        contact: (frames, 2) left, right foot contact 0..1.
        frame_time: seconds between frames.
        metadata: calc file header lines before the column names, verbatim.
        name: actor / take name.
        origin: hip position at the first frame (cm, global BVH axes) when
            known (X is relative to it); lets calc -> BVH restore the absolute
            hip position. Calc files do not store it.
    """

    bones: tuple[str, ...]
    X: np.ndarray
    V: np.ndarray
    Q: np.ndarray
    A: np.ndarray
    W: np.ndarray
    contact: np.ndarray
    frame_time: float = DEFAULT_CALC_FRAME_TIME
    metadata: list[str] = field(default_factory=list)
    name: str = ""
    origin: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.bones = tuple(self.bones)
        if self.origin is not None:
            self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        n = len(self.bones)
        for key, width in (("X", 3), ("V", 3), ("Q", 4), ("A", 3), ("W", 3)):
            arr = np.asarray(getattr(self, key), dtype=np.float64)
            if arr.ndim == 2:
                arr = arr[None]
            if arr.ndim != 3 or arr.shape[1:] != (n, width):
                raise SkeletonMismatchError(f"calc {key} has shape {arr.shape}, expected (frames, {n}, {width})")
            setattr(self, key, arr)
        contact = np.asarray(self.contact, dtype=np.float64).reshape(-1, 2)
        self.contact = contact
        frames = {self.X.shape[0], self.V.shape[0], self.Q.shape[0], self.A.shape[0], self.W.shape[0], contact.shape[0]}
        if len(frames) != 1:
            raise SkeletonMismatchError(f"calc arrays disagree on the frame count: {sorted(frames)}")
        if not (np.isfinite(self.frame_time) and self.frame_time > 0):
            raise ValueError(f"frame_time must be a positive number of seconds, got {self.frame_time!r}")

    @property
    def n_frames(self) -> int:
        return int(self.X.shape[0])

    @property
    def n_bones(self) -> int:
        return len(self.bones)

    @property
    def duration(self) -> float:
        return self.n_frames * self.frame_time

    def bone_index(self, bone: str) -> int:
        try:
            return self.bones.index(bone)
        except ValueError:
            raise KeyError(f"no bone {bone!r} in calc data (bones: {', '.join(self.bones[:8])}...)") from None

    @classmethod
    def trusted(
        cls,
        bones: tuple[str, ...],
        X: np.ndarray,
        V: np.ndarray,
        Q: np.ndarray,
        A: np.ndarray,
        W: np.ndarray,
        contact: np.ndarray,
        frame_time: float,
        metadata: list[str],
        name: str,
        origin: np.ndarray | None,
    ) -> CalcData:
        """Calc data from float64 arrays already of the checked shapes: no checks, no copies (``__post_init__`` skipped).

        For hot paths whose arrays come from validated calc data or from
        code that builds them in these shapes; everything else uses the constructor.
        """
        out = object.__new__(cls)
        out.bones, out.frame_time, out.metadata, out.name, out.origin = bones, frame_time, metadata, name, origin
        out.X, out.V, out.Q, out.A, out.W, out.contact = X, V, Q, A, W, contact
        return out

    def frame(self, i: int) -> CalcData:
        """Frame ``i`` (negative: from the end) as one-frame calc data (views, no copy); IndexError out of range."""
        n = self.n_frames
        if not -n <= i < n:
            raise IndexError(f"calc frame {i} out of range for {n} frames")
        i %= n
        return self.slice(i, i + 1)

    def slice(self, start: int = 0, stop: int | None = None) -> CalcData:
        """Frames ``start`` to ``stop`` (a Python slice of the frames; views, no copy)."""
        s = slice(start, stop)
        # rows of arrays this object already validated: the checks cost more than the slicing
        return CalcData.trusted(
            self.bones,
            self.X[s],
            self.V[s],
            self.Q[s],
            self.A[s],
            self.W[s],
            self.contact[s],
            self.frame_time,
            self.metadata,
            self.name,
            self.origin,
        )

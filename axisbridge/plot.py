"""Plots of BVH and calc quantities over time (our answer to the vendor's Datavisualizer).

Quantities (one panel per quantity x bone; rows = quantities, columns = bones):

=============  ================================================================
``rotation``   BVH rotation channels, degrees, local to the parent (in file order)
``position``   global joint position, cm, BVH axes (X north, Y up, Z east), by FK
``X``          calc displacement, m, N-E-D (origin = hip at the first frame)
``V``          calc velocity, m/s, N-E-D
``Q``          calc orientation, unit quaternion s x y z, global BVH axes
``A``          calc acceleration, g (gravity included), sensor module axes
``W``          calc angular velocity, rad/s, sensor module axes
=============  ================================================================

A take's calc quantities come from ``Take.to_calc()``; calc data's
``rotation``/``position`` from ``Take.from_calc(calc, skeleton)``. matplotlib is
the optional extra ``axisbridge[plot]``; the Agg backend is used (no display).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from axisbridge.errors import AxisBridgeError, ExtraNotInstalledError, SkeletonMismatchError
from axisbridge.formats import load, load_calc, resolve_skeleton
from axisbridge.formats._files import create
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["QUANTITIES", "PlotError", "plot", "plot_file", "series"]


class PlotError(AxisBridgeError, ValueError):
    """A plot request that cannot be met: unknown quantity, empty time window."""


QUANTITIES = ("rotation", "position", "X", "V", "Q", "A", "W")

# quantity -> (y label, component legend labels)
_LABELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "position": ("position (cm, global BVH axes)", ("X north (cm)", "Y up (cm)", "Z east (cm)")),
    "X": ("X displacement (m, N-E-D)", ("X north (m)", "X east (m)", "X down (m)")),
    "V": ("V velocity (m/s, N-E-D)", ("V north (m/s)", "V east (m/s)", "V down (m/s)")),
    "Q": ("Q orientation (global BVH axes)", ("Q s", "Q x", "Q y", "Q z")),
    "A": ("A acceleration (g, sensor axes)", ("A x (g, sensor axes)", "A y (g, sensor axes)", "A z (g, sensor axes)")),
    "W": ("W angular velocity (rad/s, sensor axes)", ("W x (rad/s)", "W y (rad/s)", "W z (rad/s)")),
}


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise ExtraNotInstalledError("plotting needs matplotlib: pip install 'axisbridge[plot]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


class _Sources:
    """Lazily derived take and calc views of the input."""

    def __init__(self, obj: Take | CalcData, skeleton: Skeleton | None) -> None:
        self.obj = obj
        self.skeleton = skeleton
        self._take: Take | None = obj if isinstance(obj, Take) else None
        self._calc: CalcData | None = obj if isinstance(obj, CalcData) else None
        self._world: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def take(self) -> Take:
        if self._take is None:
            assert self._calc is not None
            self._take = Take.from_calc(self._calc, self.skeleton)
        return self._take

    @property
    def calc(self) -> CalcData:
        if self._calc is None:
            assert self._take is not None
            self._calc = self._take.to_calc()
        return self._calc

    @property
    def world(self) -> tuple[np.ndarray, np.ndarray]:
        if self._world is None:
            self._world = self.take.world()
        return self._world


def series(src: _Sources, quantity: str, bone: str) -> tuple[np.ndarray, list[str], str]:
    """(frames, components) values, legend labels and y label of ``quantity`` for ``bone``."""
    if quantity == "rotation":
        sk = src.take.skeleton
        j = _joint(sk, bone)
        start = int(sk.channel_starts[j])
        cols = [start + k for k, c in enumerate(sk.channels[j]) if c.endswith("rotation")]
        if not cols:
            raise SkeletonMismatchError(f"joint {bone!r} has no rotation channels to plot")
        names = [f"{sk.channels[j][c - start][0]} rotation (deg)" for c in cols]
        return src.take.motion[:, cols], names, "rotation (deg, local to parent)"
    if quantity == "position":
        j = _joint(src.take.skeleton, bone)
        label, axis_names = _LABELS["position"]
        return src.world[0][:, j], list(axis_names), label
    if quantity in "XVQAW" and len(quantity) == 1:
        calc = src.calc
        if bone not in calc.bones:
            raise SkeletonMismatchError(f"no calc bone {bone!r} (bones: {', '.join(calc.bones[:8])}{', ...' if calc.n_bones > 8 else ''})")
        label, axis_names = _LABELS[quantity]
        return getattr(calc, quantity)[:, calc.bones.index(bone)], list(axis_names), label
    raise PlotError(f"unknown quantity {quantity!r} (one of {', '.join(QUANTITIES)})")


def _joint(sk: Skeleton, bone: str) -> int:
    if bone not in sk.joints:
        raise SkeletonMismatchError(
            f"no joint {bone!r} in skeleton (joints: {', '.join(sk.joints[:8])}{', ...' if sk.n_joints > 8 else ''})"
        )
    return sk.index(bone)


def plot(
    obj: Take | CalcData,
    bones: Sequence[str] | None,
    quantities: Sequence[str],
    out: str | os.PathLike[str] | None = None,
    start: float | None = None,
    end: float | None = None,
    skeleton: Skeleton | None = None,
    title: str | None = None,
    dpi: int = 110,
    overwrite: bool = True,
) -> Figure:
    """Plot ``quantities`` x ``bones`` against time (s); save a PNG to ``out`` when given.

    ``bones`` None or empty: the root joint (or the first calc bone).
    ``start``/``end``: seconds from the first frame. ``skeleton``: the avatar
    for calc data -> rotation/position (default the Axis Neuron template).
    ``out``'s suffix picks the image format; ``overwrite`` False refuses an
    ``out`` that exists (:class:`~axisbridge.errors.OutputExistsError`).
    """
    plt = _pyplot()
    bad = [q for q in quantities if q not in QUANTITIES]
    if bad:
        raise PlotError(f"unknown quantity {bad[0]!r} (one of {', '.join(QUANTITIES)})")
    if not quantities:
        raise PlotError("plot needs at least one quantity")
    src = _Sources(obj, skeleton)
    if not bones:
        bones = [obj.skeleton.joints[0] if isinstance(obj, Take) else obj.bones[0]]
    t = np.arange(obj.n_frames) * obj.frame_time
    keep = np.ones(obj.n_frames, dtype=bool)
    if start is not None:
        keep &= t >= start
    if end is not None:
        keep &= t <= end
    if not keep.any():
        raise PlotError(f"no frames between {start} s and {end} s (the take lasts {obj.duration:.3f} s)")
    # gather first so that a bad bone fails before any figure is made
    panels = [[series(src, q, b) for b in bones] for q in quantities]
    rows, cols = len(quantities), len(bones)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 2.8 * rows), sharex=True, squeeze=False)
    for r, row in enumerate(panels):
        for c, (values, names, ylabel) in enumerate(row):
            ax = axes[r][c]
            for k, name in enumerate(names):
                ax.plot(t[keep], values[keep, k], linewidth=1.0, label=name)
            ax.set_title(f"{bones[c]}: {quantities[r]}", fontsize=10)
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="best", framealpha=0.7)
            if r == rows - 1:
                ax.set_xlabel("time (s)")
    fig.suptitle(title or obj.name or "", fontsize=11)
    fig.tight_layout()
    if out is not None:
        with create(out, "wb", overwrite) as fh:
            fig.savefig(fh, dpi=dpi, format=Path(out).suffix.lstrip(".").lower() or None)
        plt.close(fig)
    figure: Figure = fig
    return figure


def plot_file(
    path: str | os.PathLike[str],
    bones: Sequence[str] | None,
    quantities: Sequence[str],
    out: str | os.PathLike[str],
    start: float | None = None,
    end: float | None = None,
    skeleton: str | os.PathLike[str] | Skeleton | None = None,
    frame_time: float | None = None,
    overwrite: bool = True,
) -> Path:
    """Read ``path`` (.bvh, .calc, .mcap) and write the plot to ``out`` (PNG; ``overwrite`` as :func:`plot`); returns ``out``."""

    _pyplot()  # fail early, before reading, when matplotlib is missing
    path = Path(path)
    obj: Take | CalcData = load_calc(path, frame_time=frame_time) if path.suffix.lower() == ".calc" else load(path, frame_time=frame_time)
    plot(obj, bones, quantities, out, start, end, resolve_skeleton(skeleton), title=path.name, overwrite=overwrite)
    return Path(out)

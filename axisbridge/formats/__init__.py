"""Files: load and save by suffix.

=========  ===============================  ==========================================
suffix     :func:`load` (a Take)            :func:`save` (a Take or CalcData)
=========  ===============================  ==========================================
``.bvh``   :func:`~.bvh.read_bvh`           :func:`~.bvh.write_bvh` (CalcData: ``to_take``)
``.calc``  :func:`~.calc.read_calc`, then   :func:`~.calc.write_calc` (Take: ``to_calc``)
           ``to_take(skeleton)``
``.csv``   :func:`~.csv.read_csv` (needs    :func:`~.csv.write_csv` (``world=``);
           ``skeleton=``)                   CalcData: :func:`~.csv.write_calc_csv`
``.mcap``  ``axisbridge.formats.mcap``      ``axisbridge.formats.mcap``
=========  ===============================  ==========================================

:func:`load_calc` gives calc data (:class:`CalcData`) for any of them.
``skeleton`` options accept a :class:`Skeleton`, a :class:`Take` or the path
of a BVH file whose header gives the offsets and channel layout; the default
is the Axis Neuron template (SPEC section 3).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

from axisbridge.errors import RecordingError, UnsupportedFormatError
from axisbridge.formats.bvh import read_bvh, write_bvh
from axisbridge.formats.calc import read_calc, write_calc
from axisbridge.formats.csv import read_csv, write_calc_csv, write_csv
from axisbridge.formats.mcap import load_mcap, load_mcap_calc, save_mcap
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take, calc_to_take

__all__ = ["load", "save", "load_calc", "resolve_skeleton", "READ_SUFFIXES", "WRITE_SUFFIXES"]

log = logging.getLogger(__name__)

READ_SUFFIXES = (".bvh", ".calc", ".mcap", ".csv")
WRITE_SUFFIXES = (".bvh", ".calc", ".csv", ".mcap")

SkeletonLike = Skeleton | Take | str | os.PathLike[str] | None


def _suffix(path: str | os.PathLike[str], allowed: tuple[str, ...], verb: str) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise UnsupportedFormatError(f"{path}: cannot {verb} {suffix or 'files without a suffix'!s} (supported: {', '.join(allowed)})")
    return suffix


def resolve_skeleton(skeleton: SkeletonLike) -> Skeleton | None:
    """A :class:`Skeleton` from a skeleton, a take or a BVH path; None stays None (the template)."""
    if skeleton is None or isinstance(skeleton, Skeleton):
        return skeleton
    if isinstance(skeleton, Take):
        return skeleton.skeleton

    return read_bvh(skeleton).skeleton


def load(
    path: str | os.PathLike[str],
    *,
    skeleton: SkeletonLike = None,
    frame_time: float | None = None,
    actor: str | None = None,
    name: str | None = None,
) -> Take:
    """Read ``path`` as a :class:`Take`.

    ``skeleton``: for .calc (offsets and channel layout of the result) and
    .csv (required). ``frame_time`` (s): for .calc (default 1/120) and .csv
    (default the time column's step); for .bvh it overrides the file's.
    ``actor``: which actor of a .mcap recording.
    """
    suffix = _suffix(path, READ_SUFFIXES, "read")
    if suffix == ".bvh":
        take = read_bvh(path, name=name)
        if frame_time is not None:
            take = Take(take.skeleton, take.motion, frame_time, take.name)
        return take
    if suffix == ".calc":
        calc = load_calc(path, frame_time=frame_time, name=name)

        take = calc_to_take(calc, resolve_skeleton(skeleton))
        take.name = calc.name
        return take
    if suffix == ".csv":
        sk = resolve_skeleton(skeleton)
        if sk is None:
            raise UnsupportedFormatError(f"{path}: reading a CSV needs skeleton= (a Skeleton or a BVH file with its layout)")
        return read_csv(path, sk, frame_time=frame_time, name=name)

    take = load_mcap(path, actor=actor)
    if frame_time is not None:
        take = Take(take.skeleton, take.motion, frame_time, take.name)
    return take


def load_calc(
    path: str | os.PathLike[str],
    *,
    frame_time: float | None = None,
    name: str | None = None,
    bones: tuple[str, ...] | None = None,
    actor: str | None = None,
) -> CalcData:
    """Read ``path`` as :class:`CalcData`.

    .calc directly; .mcap its recorded ``calc/`` frames when it has them;
    anything else via ``Take.to_calc`` (central differences).
    """
    suffix = _suffix(path, READ_SUFFIXES, "read")
    if suffix == ".calc":
        return read_calc(path, frame_time, name=name)  # None: the file's frame-time: line, else the default
    if suffix == ".mcap" and bones is None:
        try:
            calc = load_mcap_calc(path, actor=actor)
        except RecordingError as err:
            log.info("%s: no recorded calc frames (%s); computing them from the BVH frames", path, err)
        else:
            if frame_time is not None:
                calc.frame_time = frame_time
            return calc
    take = load(path, frame_time=frame_time, actor=actor, name=name)
    calc = take.to_calc(bones=bones)
    calc.name = take.name
    return calc


def save(
    obj: Take | CalcData,
    path: str | os.PathLike[str],
    *,
    world: bool = False,
    precision: int | None = None,
    skeleton: SkeletonLike = None,
    bones: tuple[str, ...] | None = None,
    overwrite: bool = True,
    **options: Any,
) -> None:
    """Write a :class:`Take` or :class:`CalcData` to ``path`` by suffix, converting as needed.

    ``world``: CSV of global positions and rotations instead of channels.
    ``precision``: decimals (None = exact). ``skeleton``: the avatar for
    CalcData -> .bvh / .mcap. ``bones``: the calc bone set for Take -> .calc.
    ``progress``: a callable given the rows written so far. ``overwrite``
    False refuses a ``path`` that exists (:class:`~axisbridge.errors.OutputExistsError`,
    also when it appears while the data are converted: the file is created exclusively).
    """
    suffix = _suffix(path, WRITE_SUFFIXES, "write")
    progress = options.pop("progress", None)
    if options:
        raise TypeError(f"save() got unexpected options: {', '.join(sorted(options))}")
    if not isinstance(obj, (Take, CalcData)):
        raise TypeError(f"save() needs a Take or CalcData, got {type(obj).__name__}")
    if suffix == ".calc":
        calc = obj if isinstance(obj, CalcData) else obj.to_calc(bones=bones)
        write_calc(calc, path, precision=precision, progress=progress, overwrite=overwrite)
        return
    if suffix == ".csv" and isinstance(obj, CalcData) and not world:
        write_calc_csv(obj, path, precision=precision, progress=progress, overwrite=overwrite)
        return
    take = obj if isinstance(obj, Take) else _calc_take(obj, skeleton)
    if suffix == ".bvh":
        write_bvh(take, path, precision=precision, progress=progress, overwrite=overwrite)
    elif suffix == ".csv":
        write_csv(take, path, world=world, precision=precision, progress=progress, overwrite=overwrite)
    else:
        save_mcap(take, path, overwrite=overwrite)


def _calc_take(calc: CalcData, skeleton: SkeletonLike) -> Take:

    take = calc_to_take(calc, resolve_skeleton(skeleton))
    take.name = calc.name or take.name
    return take

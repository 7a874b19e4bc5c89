"""``axisbridge convert IN OUT``: between .bvh, .calc, .mcap and .bvh, .calc, .csv, by suffix.

* BVH/MCAP -> calc: ``Take.to_calc`` (central differences), ``--bones 21|59``.
* calc -> BVH: ``Take.from_calc`` over ``--skeleton AVATAR.bvh`` (offsets
  and channel layout; default the Axis Neuron template).
* -> CSV: channel values, or with ``--world`` global positions (cm) and
  rotations; a calc input without ``--world`` gives the calc columns.
* ``--rotation-order`` re-expresses BVH output in another Euler order (same pose).

A .bvh or .calc IN is streamed (read in blocks of frames, written as it
goes: memory stays flat with the take's length, the bytes are those of the
whole-take conversion); an .mcap IN is converted whole in memory.
A progress bar is drawn on stderr when it is a terminal.

An existing OUT is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from axisbridge.cli import description, existing_file, input_file, positive_float
from axisbridge.cli.outputs import add_overwrite, new_output
from axisbridge.cli.progress import Progress
from axisbridge.errors import UnsupportedFormatError
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

__all__ = ["register", "run", "convert", "reorder_rotations", "positive_float", "rotation_order"]

IN_SUFFIXES = (".bvh", ".calc", ".mcap")
OUT_SUFFIXES = (".bvh", ".calc", ".csv", ".mcap")
STREAMED_OUT = (".bvh", ".calc", ".csv", ".mcap")
"""Outputs a .bvh or .calc input is streamed to (read in blocks, written as it goes)."""


def rotation_order(text: str) -> str:
    """argparse type: one of the six Euler orders (XYZ, XZY, YXZ, YZX, ZXY, ZYX)."""
    order = text.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise argparse.ArgumentTypeError(f"{text!r} is not a rotation order (one of XYZ XZY YXZ YZX ZXY ZYX)")
    return order


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "convert",
        help="convert between .bvh, .calc, .mcap and .bvh, .calc, .csv",
        description=description(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("input", metavar="IN", type=input_file, help="input file: .bvh, .calc or .mcap (@demo: the bundled demo take)")
    parser.add_argument("output", metavar="OUT", help="output file: .bvh, .calc, .csv (or .mcap)")
    parser.add_argument(
        "--skeleton",
        metavar="AVATAR.bvh",
        help="avatar BVH giving offsets and channel layout for calc input (default: Axis Neuron template)",
    )
    parser.add_argument(
        "--frame-time", type=positive_float, metavar="S", help="seconds per frame (calc files store none: default 1/120; overrides a BVH's)"
    )
    parser.add_argument("--world", action="store_true", help="CSV of global positions (cm, BVH axes) and rotations (s x y z) per joint")
    parser.add_argument("--rotation-order", type=rotation_order, metavar="ORDER", help="write BVH rotations in this Euler order, e.g. ZXY")
    parser.add_argument("--bones", type=int, choices=(21, 59), help="calc output: 21 body segments or 59 with fingers (Axis skeletons)")
    parser.add_argument(
        "--precision", type=int, choices=range(10), metavar="N", help="decimals to write (default: exact, the input's own precision)"
    )
    parser.add_argument("--actor", help="which actor of an .mcap recording")
    add_overwrite(parser, "OUT")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    for path, allowed, role in ((src, IN_SUFFIXES, "IN"), (dst, OUT_SUFFIXES, "OUT")):
        if path.suffix.lower() not in allowed:
            args.command_parser.error(f"{role} {path}: unsupported suffix {path.suffix or '(none)'!r}; use one of {', '.join(allowed)}")
    existing_file(args.input, "IN")
    new_output(args.output, args.overwrite, reads=(args.input, args.skeleton))
    frames = convert(
        src,
        dst,
        skeleton=args.skeleton,
        frame_time=args.frame_time,
        world=args.world,
        order=args.rotation_order,
        bones=args.bones,
        precision=args.precision,
        actor=args.actor,
        overwrite=args.overwrite,
    )
    print(f"wrote {dst} ({frames} frames)")
    return 0


def convert(
    src: Path,
    dst: Path,
    *,
    skeleton: str | None = None,
    frame_time: float | None = None,
    world: bool = False,
    order: str | None = None,
    bones: int | None = None,
    precision: int | None = None,
    actor: str | None = None,
    overwrite: bool = True,
) -> int:
    """Convert ``src`` to ``dst`` (see the module notes); returns the frame count written.

    ``overwrite`` False refuses a ``dst`` that exists (:class:`~axisbridge.errors.OutputExistsError`).
    """
    from axisbridge.formats import load, load_calc, resolve_skeleton, save
    from axisbridge.model.presets import calc_bones_for

    in_suffix, out_suffix = src.suffix.lower(), dst.suffix.lower()
    with Progress(f"convert {src.name}", unit="frames") as bar:
        if in_suffix == ".bvh" and out_suffix in STREAMED_OUT:
            return _convert_bvh(src, dst, frame_time, world, order, bones, precision, overwrite, bar)
        if in_suffix == ".calc" and out_suffix in STREAMED_OUT:
            return _convert_calc(src, dst, skeleton, frame_time, world, order, bones, precision, overwrite, bar)
        bar.set_stage("reading")
        avatar: Skeleton | None = resolve_skeleton(skeleton)
        obj: Take | CalcData
        if in_suffix == ".calc" or (in_suffix == ".mcap" and out_suffix == ".calc" and not bones):
            obj = load_calc(src, frame_time=frame_time, actor=actor)  # a recording's own calc frames
        else:
            obj = load(src, frame_time=frame_time, actor=actor)
        bar.set_stage("converting", obj.n_frames)
        if out_suffix == ".calc":
            if isinstance(obj, Take):
                obj = obj.to_calc(bones=calc_bones_for(obj.skeleton, bones) if bones else None)
            elif bones and bones != obj.n_bones:
                obj = _subset_bones(obj, bones)
        elif isinstance(obj, CalcData) and (out_suffix != ".csv" or world):
            if order is not None and avatar is None:
                from axisbridge.model.presets import axis_neuron_skeleton

                avatar = axis_neuron_skeleton(rotation_order=order)
            elif order is not None and avatar is not None:
                avatar = avatar.with_rotation_order(order)
            obj = Take.from_calc(obj, avatar)
        elif isinstance(obj, Take) and order is not None:
            obj = reorder_rotations(obj, order)
        bar.set_stage("writing", obj.n_frames)
        save(obj, dst, world=world, precision=precision, progress=bar.update, overwrite=overwrite)
        return obj.n_frames


def _convert_bvh(
    src: Path,
    dst: Path,
    frame_time: float | None,
    world: bool,
    order: str | None,
    bones: int | None,
    precision: int | None,
    overwrite: bool,
    bar: Progress,
) -> int:
    """BVH -> .bvh, .calc, .csv, streamed (:mod:`axisbridge.formats.streaming`): memory stays flat with the take's length."""
    from axisbridge.formats.bvh import BvhReader
    from axisbridge.formats.streaming import convert_bvh
    from axisbridge.model.presets import calc_bones_for

    reader = BvhReader.open(src)
    if frame_time is not None:
        reader.frame_time = frame_time
    sk = reader.skeleton
    transform = None
    if order is not None and dst.suffix.lower() != ".calc":
        new = sk.with_rotation_order(order)
        if new.channels != sk.channels:
            old = sk

            def transform(motion: np.ndarray) -> np.ndarray:
                return reorder_rotations(Take(old, motion, reader.frame_time), order).motion

            sk = new
    return convert_bvh(
        reader,
        dst,
        skeleton=sk,
        transform=transform,
        world=world,
        bones=calc_bones_for(sk, bones) if bones else None,
        precision=precision,
        overwrite=overwrite,
        stage=bar.set_stage,
        count=bar.update,
    )


def _convert_calc(
    src: Path,
    dst: Path,
    skeleton: str | None,
    frame_time: float | None,
    world: bool,
    order: str | None,
    bones: int | None,
    precision: int | None,
    overwrite: bool,
    bar: Progress,
) -> int:
    """calc -> .bvh, .calc, .csv, .mcap, streamed: the calc rows read in blocks, converted and written as they come."""
    from axisbridge.formats import resolve_skeleton
    from axisbridge.formats.calc import CalcReader
    from axisbridge.formats.streaming import CalcMotion, convert_bvh, convert_calc

    reader = CalcReader(src, frame_time)
    out = dst.suffix.lower()
    if out == ".calc" or (out == ".csv" and not world):
        n_bones = len(reader.bones)
        select = None if out != ".calc" or not bones or bones == n_bones else lambda calc: _subset_bones(calc, bones)
        return convert_calc(reader, dst, select=select, precision=precision, overwrite=overwrite, stage=bar.set_stage, count=bar.update)
    avatar: Skeleton | None = resolve_skeleton(skeleton)
    if avatar is None:
        from axisbridge.model.presets import axis_neuron_skeleton

        avatar = axis_neuron_skeleton(name=reader.name) if order is None else axis_neuron_skeleton(rotation_order=order)
    elif order is not None:
        avatar = avatar.with_rotation_order(order)
    return convert_bvh(
        CalcMotion(reader, avatar), dst, world=world, precision=precision, overwrite=overwrite, stage=bar.set_stage, count=bar.update
    )


def _subset_bones(calc: CalcData, bones: int) -> CalcData:
    from axisbridge.model.presets import CALC_BONES_21

    if bones != 21 or calc.bones[:21] != CALC_BONES_21:
        raise UnsupportedFormatError(f"--bones {bones}: the input has {calc.n_bones} calc bones; only 59 -> 21 can be selected")
    s = slice(0, 21)
    return CalcData(
        calc.bones[s],
        calc.X[:, s],
        calc.V[:, s],
        calc.Q[:, s],
        calc.A[:, s],
        calc.W[:, s],
        calc.contact,
        calc.frame_time,
        [],
        calc.name,
        calc.origin,
    )


def reorder_rotations(take: Take, order: str) -> Take:
    """The same poses with every joint's rotation channels in Euler ``order`` (positions kept)."""
    from axisbridge.kinematics.fk import forward_kinematics, motion_from_pose

    old = take.skeleton
    new = old.with_rotation_order(order)
    if new.channels == old.channels:
        return take
    pos, quat = forward_kinematics(old, take.motion)
    column = {name: i for i, name in enumerate(old.channel_names)}
    template = np.zeros((take.n_frames, new.n_channels))
    for i, name in enumerate(new.channel_names):
        if name.endswith("position"):
            template[:, i] = take.motion[:, column[name]]
    root = old.parents.index(-1)
    motion = motion_from_pose(new, quat, pos[:, root], template=template)
    return Take(new, motion, take.frame_time, take.name)

"""``axisbridge inspect FILE``: skeleton, frame count, rate, duration and value ranges.

BVH and MCAP: joints, channels, rotation order(s), End Sites, then ranges of
the position channels (cm) and rotation channels (degrees) per axis. Calc:
bones, metadata keys, ranges of X (m), V (m/s), Q, A (g), W (rad/s) per
component and of foot contact. ``--json`` prints the same as one JSON object;
``--tree`` adds the joint hierarchy. For a recording a ``damage`` line
counts the damaged chunks and spans that were skipped (each also a warning
naming its byte offset) and says where a recording cut short ends; a
``topics`` list gives each topic's actor, message count, span, rate and
``seq`` gaps.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from axisbridge.cli import description, existing_file, input_file, positive_float
from axisbridge.errors import ProtocolError
from axisbridge.formats.calc import stored_frame_time
from axisbridge.model.calc import CalcData
from axisbridge.protocols import payload as pl
from axisbridge.take import Take

__all__ = ["register", "run", "describe"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("inspect", help="summarise a .bvh, .calc or .mcap file", description=description(__doc__))
    parser.add_argument("file", metavar="FILE", type=input_file, help=".bvh, .calc or .mcap file (@demo: the bundled demo take)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--tree", action="store_true", help="also list the joint hierarchy")
    parser.add_argument("--frame-time", type=positive_float, metavar="S", help="seconds per frame for a calc file (default 1/120)")
    parser.add_argument("--actor", help="which actor of an .mcap recording")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from axisbridge.formats import READ_SUFFIXES, load, load_calc

    path = Path(args.file)
    if path.suffix.lower() not in READ_SUFFIXES or path.suffix.lower() == ".csv":
        args.command_parser.error(f"FILE {path}: unsupported suffix {path.suffix or '(none)'!r}; use .bvh, .calc or .mcap")
    existing_file(args.file)
    report = None
    obj: Take | CalcData
    if path.suffix.lower() == ".mcap":
        from axisbridge.formats.mcap import ReadReport, load_mcap

        report = ReadReport()
        obj = load_mcap(path, actor=args.actor, report=report)
    else:
        obj = load_calc(path, frame_time=args.frame_time) if path.suffix.lower() == ".calc" else load(path, actor=args.actor)
    info = describe(obj, path, frame_time_given=args.frame_time is not None)
    if report is not None:
        info["damage"] = dataclasses.asdict(report)
        info["topics"] = recording_topics(path)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(_text(info, tree=args.tree))
    return 0


def _range(values: np.ndarray) -> list[float] | None:
    if values.size == 0:
        return None
    return [float(np.min(values)), float(np.max(values))]


def describe(obj: Take | CalcData, path: Path | None = None, frame_time_given: bool = True) -> dict[str, Any]:
    """A JSON-ready summary of a take or calc data (units in the key names)."""
    info: dict[str, Any] = {"file": None if path is None else str(path), "name": obj.name}
    info["frames"] = obj.n_frames
    info["frame_time_s"] = obj.frame_time
    info["fps"] = 1.0 / obj.frame_time
    info["duration_s"] = obj.duration
    if isinstance(obj, CalcData):
        info["format"] = "calc"
        stored = stored_frame_time(obj.metadata) is not None
        info["frame_time_source"] = (
            "given" if frame_time_given else "the file's frame-time: line" if stored else "default (Axis Neuron's calc files store no rate)"
        )
        info["bones"] = list(obj.bones)
        info["metadata_keys"] = [line.split(None, 1)[0] for line in obj.metadata if line.strip()]
        ranges: dict[str, Any] = {}
        for q, unit, comps in (("X", "m", "xyz"), ("V", "m/s", "xyz"), ("Q", "", "sxyz"), ("A", "g", "xyz"), ("W", "rad/s", "xyz")):
            arr = getattr(obj, q)
            ranges[q] = {"unit": unit, **{c: _range(arr[..., k]) for k, c in enumerate(comps)}}
        ranges["contact"] = {"unit": "", "left": _range(obj.contact[:, 0]), "right": _range(obj.contact[:, 1])}
        info["ranges"] = ranges
        return info
    sk = obj.skeleton
    info["format"] = "bvh"
    orders = Counter(o for o in sk.joint_rotation_orders if o)
    info["skeleton"] = {
        "joints": sk.n_joints,
        "channels": sk.n_channels,
        "root": [sk.joints[i] for i, p in enumerate(sk.parents) if p < 0],
        "rotation_orders": dict(orders.most_common()),
        "channel_counts": dict(sorted(Counter(len(c) for c in sk.channels).items())),
        "end_sites": list(sk.end_sites),
        "hierarchy": [
            {
                "joint": j,
                "parent": (sk.joints[p] if p >= 0 else None),
                "offset_cm": sk.offsets[i].tolist(),
                "channels": list(sk.channels[i]),
            }
            for i, (j, p) in enumerate(zip(sk.joints, sk.parents))
        ],
    }
    ranges = {"position_cm": {}, "rotation_deg": {}}
    for kind, key in (("position", "position_cm"), ("rotation", "rotation_deg")):
        for axis in "XYZ":
            cols = [i for i, name in enumerate(sk.channel_names) if name.endswith(f".{axis}{kind}")]
            if cols:
                ranges[key][axis] = _range(obj.motion[:, cols])
    info["ranges"] = ranges
    return info


MAX_TOPICS = 1024
"""Topics ``inspect`` lists of a recording; messages of further topics are counted under ``other``."""


def recording_topics(path: Path) -> dict[str, dict[str, Any]]:
    """Per topic of a recording: its actor, message count, span (s, log times), rate (Hz) and ``seq`` gaps.

    A gap is a ``seq`` that is not one more than the topic's one before (a
    drop or a restart); a payload that does not decode is counted in ``bad``.
    The reader's damage warnings are not repeated (the take's read said them).
    """
    from axisbridge.formats.mcap import RecordingReader
    from axisbridge.formats.mcap import log as reader_log

    topics: dict[str, dict[str, Any]] = {}
    last_seq: dict[str, int] = {}
    quiet, reader_log.disabled = reader_log.disabled, True
    try:
        for m in RecordingReader(path):  # one message at a time: memory stays flat with the recording's length
            topic = m.topic if m.topic in topics or len(topics) < MAX_TOPICS else "other"
            t = topics.setdefault(topic, {"actor": topic.partition("/")[2], "messages": 0, "first_ns": m.log_time_ns, "gaps": 0, "bad": 0})
            t["messages"] += 1
            t["last_ns"] = m.log_time_ns
            try:
                seq = pl.decode(m.payload)["seq"]
            except ProtocolError:
                t["bad"] += 1
                continue
            if topic in last_seq and seq != last_seq[topic] + 1:
                t["gaps"] += 1
            last_seq[topic] = seq
    finally:
        reader_log.disabled = quiet
    for t in topics.values():
        span = (t.pop("last_ns") - t.pop("first_ns")) * 1e-9
        t["span_s"] = span
        t["rate_hz"] = (t["messages"] - 1) / span if span > 0 else None
    return topics


def _damage(d: dict[str, Any]) -> str:
    """The damage line of a recording: what the reader skipped, or none."""
    parts = []
    if d["damaged_chunks"] or d["damaged_spans"]:
        chunks, spans = d["damaged_chunks"], d["damaged_spans"]
        parts.append(
            f"{chunks} damaged chunk{'s' * (chunks != 1)} and {spans} damaged span{'s' * (spans != 1)} skipped ({d['skipped_bytes']} bytes)"
        )
    if d["skipped_messages"]:
        parts.append(f"{d['skipped_messages']} messages skipped")
    if d["truncated_at"] is not None:
        parts.append(f"cut short at byte {d['truncated_at']}")
    return "; ".join(parts) or "none"


def _fmt_range(r: list[float] | None) -> str:
    return "-" if r is None else f"{r[0]:.4g} .. {r[1]:.4g}"


def _text(info: dict[str, Any], tree: bool = False) -> str:
    out = [f"file:       {info['file']}  ({info['format']})"]
    if info["format"] == "bvh":
        sk = info["skeleton"]
        orders = ", ".join(f"{o} x{n}" for o, n in sk["rotation_orders"].items()) or "none"
        counts = ", ".join(f"{n} joint{'s' if n != 1 else ''} with {c}" for c, n in sk["channel_counts"].items())
        out.append(f"skeleton:   {sk['joints']} joints, {sk['channels']} channels ({counts}), root {', '.join(sk['root'])}")
        out.append(f"rotations:  {orders}")
        ends = sk["end_sites"]
        out.append(f"end sites:  {len(ends)}" + (f" ({', '.join(ends[:6])}{', ...' if len(ends) > 6 else ''})" if ends else ""))
    else:
        bones = info["bones"]
        out.append(f"bones:      {len(bones)} ({', '.join(bones[:6])}{', ...' if len(bones) > 6 else ''})")
        out.append(f"metadata:   {', '.join(info['metadata_keys']) or 'none'}")
    ft_note = f" [{info['frame_time_source']}]" if "frame_time_source" in info else ""
    out.append(f"frames:     {info['frames']}")
    out.append(f"frame time: {info['frame_time_s']:.6g} s ({info['fps']:.4g} fps){ft_note}")
    out.append(f"duration:   {info['duration_s']:.3f} s")
    if "damage" in info:
        out.append(f"damage:     {_damage(info['damage'])}")
    if "topics" in info:
        out.append("topics:")
        for topic, t in sorted(info["topics"].items()):
            rate = "" if t["rate_hz"] is None else f", {t['rate_hz']:.4g} Hz"
            bad = f", {t['bad']} undecodable" if t["bad"] else ""
            out.append(f"  {topic}: {t['messages']} messages over {t['span_s']:.3f} s{rate}, {t['gaps']} seq gaps{bad}")
    out.append("ranges:")
    if info["format"] == "bvh":
        for key, label in (("position_cm", "positions (cm)"), ("rotation_deg", "rotations (deg)")):
            axes = info["ranges"][key]
            if axes:
                out.append(f"  {label:16s} " + "   ".join(f"{a}: {_fmt_range(r)}" for a, r in axes.items()))
        if tree:
            out.append("hierarchy:")
            depth: dict[str, int] = {}
            for row in info["skeleton"]["hierarchy"]:
                d = 0 if row["parent"] is None else depth[row["parent"]] + 1
                depth[row["joint"]] = d
                chans = " ".join(c[0] + c[1:4] for c in row["channels"])
                off = " ".join(f"{v:.4g}" for v in row["offset_cm"])
                out.append(f"  {'  ' * d}{row['joint']}  [{chans}]  offset {off}")
    else:
        for q, r in info["ranges"].items():
            unit = f" ({r['unit']})" if r["unit"] else ""
            comps = "   ".join(f"{c}: {_fmt_range(v)}" for c, v in r.items() if c != "unit")
            out.append(f"  {q + unit:12s} {comps}")
    return "\n".join(out)

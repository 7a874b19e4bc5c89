"""OSC encoding cost of one frame: our struct encoder vs python-osc's builders, same run.

Frames: the 59-joint Axis Neuron skeleton, (a) as VMC (Root/Pos + 50 Bone/Pos
+ OK + T = 53 messages) and (b) as the native profile (59 joint messages).
Both encoders get the same precomputed numbers; the pose computation (BVH
values -> VMC local poses / global FK) is timed on its own line.

    python benchmarks/bench_osc.py                                          # print a markdown section
    python benchmarks/bench_osc.py --json benchmarks/results/bench_osc.json  # also write the results as JSON
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable
from importlib.metadata import version

import numpy as np
from _results import TIMING_NOTE, add_json_option, write_results  # benchmarks/_results.py
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.protocols.osc import pack_elements
from axisbridge.protocols.vmc import VmcEncoder, VmcMapping
from axisbridge_plugins.sinks.osc import NativeEncoder


def per_call_us(fn: Callable[[], object], min_time: float = 0.3, repeats: int = 7) -> float:
    """Median over ``repeats`` of the mean time per call (microseconds)."""
    n = 1
    while True:
        t = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t > min_time / 10:
            break
        n *= 2
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t) / n * 1e6)
    return statistics.median(runs)


def pythonosc_bundle(messages: list[tuple[str, list[tuple[object, str]]]]) -> bytes:
    bundle = OscBundleBuilder(IMMEDIATELY)
    for address, args in messages:
        b = OscMessageBuilder(address)
        for value, kind in args:
            b.add_arg(value, kind)
        bundle.add_content(b.build())
    return bundle.build().dgram


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_json_option(parser)
    args = parser.parse_args()

    sk = axis_neuron_skeleton(name="demo")
    rng = np.random.default_rng(0)
    values = rng.uniform(-45, 45, sk.n_channels)
    values[:3] = (0.0, 95.0, 0.0)

    mapping = VmcMapping.from_skeleton(sk)
    vmc = VmcEncoder(mapping)
    root, bones = mapping.unity_pose(values)  # the OSC sink's per-frame path
    native = NativeEncoder("demo", sk)
    native_rows = native.poses(values)

    vmc_msgs = [("/VMC/Ext/Root/Pos", [("root", "s")] + [(float(x), "f") for x in root])]
    vmc_msgs += [("/VMC/Ext/Bone/Pos", [(n, "s")] + [(float(x), "f") for x in row]) for n, row in zip(mapping.names, bones)]
    vmc_msgs += [("/VMC/Ext/OK", [(1, "i")]), ("/VMC/Ext/T", [(1.5, "f")])]
    native_msgs = [(f"/axisbridge/demo/{j}", [(float(x), "f") for x in row]) for j, row in zip(sk.joints, native_rows)]

    rows: list[tuple[str, float, float]] = []
    ours_vmc = per_call_us(lambda: pack_elements(vmc.encode_pose(root, bones, 1.5), 1472))
    ours_vmc_one = per_call_us(lambda: pack_elements(vmc.encode_pose(root, bones, 1.5), 1 << 20))
    theirs_vmc = per_call_us(lambda: pythonosc_bundle(vmc_msgs), min_time=1.0)
    rows.append(("VMC frame, 53 messages, split into 1472-byte bundles", ours_vmc, theirs_vmc))
    rows.append(("VMC frame, 53 messages, one bundle", ours_vmc_one, theirs_vmc))
    ours_native = per_call_us(lambda: pack_elements(native._rows.encode(native_rows), 1472))
    theirs_native = per_call_us(lambda: pythonosc_bundle(native_msgs), min_time=1.0)
    rows.append(("native frame, 59 messages, split into 1472-byte bundles", ours_native, theirs_native))
    pose_vmc = per_call_us(lambda: mapping.unity_pose(values))
    pose_native = per_call_us(lambda: native.poses(values))

    sizes = [len(d) for d in pack_elements(vmc.encode_pose(root, bones, 1.5), 1472)]
    lines = [
        "## OSC encoding",
        "",
        f"`python benchmarks/bench_osc.py` on {platform.machine()} / Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}. One frame of the 59-joint Axis Neuron skeleton, same numbers for both encoders; "
        "median of 7 runs, microseconds per frame.",
        "",
        "| frame | axisbridge (struct + numpy) | python-osc builders | ratio |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {name} | {ours:.1f} | {theirs:.1f} | {theirs / ours:.0f}x |" for name, ours, theirs in rows]
    lines += [
        "",
        f"VMC datagrams per frame at max_datagram 1472: {len(sizes)} ({', '.join(map(str, sizes))} bytes). "
        f"Pose computation, not included above: BVH values -> VMC local poses {pose_vmc:.0f} us; "
        f"native global FK {pose_native:.0f} us.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.json is not None:
        results = {
            "frames": [
                {"frame": name, "axisbridge_us": ours, "python_osc_us": theirs, "python_osc_over_axisbridge": theirs / ours}
                for name, ours, theirs in rows
            ],
            "vmc_datagram_bytes": sizes,
            "pose_vmc_local_poses_us": pose_vmc,
            "pose_native_global_fk_us": pose_native,
        }
        write_results(args.json, results, TIMING_NOTE + " Median of 7 runs per frame.", python_osc=version("python-osc"))


if __name__ == "__main__":
    main()

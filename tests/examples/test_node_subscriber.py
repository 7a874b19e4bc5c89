"""examples/node: the Node.js subscriber (zeromq + @msgpack/msgpack) against a real ``axisbridge serve``.

``npm ci`` installs the example's locked packages (from the npm registry)
into a copy of it under the test's tmp folder, so parallel workers and the
source tree never share a ``node_modules``. Both the example and a plain
Python subscriber (pyzmq + msgpack + numpy) listen to the same hub; every
message the example prints is matched by topic and ``seq`` to the one
Python received, field by field.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from _entrypoints import ROOT
from _hubproc import DEMO_ACTOR, recording, serve_demo
from _sockets import free_port

EXAMPLE = ROOT / "examples" / "node"
EXAMPLE_FILES = ("package.json", "package-lock.json", "subscriber.mjs")
CALC_ARRAYS = (("X", 3), ("V", 3), ("Q", 4), ("A", 3), ("W", 3))


def _tools() -> tuple[str, str]:
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.fail("examples/node needs Node.js 18 or newer and npm: apt-get install nodejs npm", pytrace=False)
    return node, npm


@pytest.fixture
def installed(tmp_path: Path) -> tuple[str, Path]:
    """The example copied to tmp_path/node with its locked packages installed by ``npm ci``; returns (node, folder)."""
    node, npm = _tools()
    folder = tmp_path / "node"
    folder.mkdir()
    for name in EXAMPLE_FILES:
        shutil.copy2(EXAMPLE / name, folder / name)
    r = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=folder, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"npm ci failed:\n{r.stdout}\n{r.stderr}"
    return node, folder


def _python_decode(payload: bytes) -> dict[str, Any]:
    """What a Python client decodes: msgpack, then each ``bin`` as little-endian float32 rows."""
    msg: dict[str, Any] = msgpack.unpackb(payload)
    for key, width in CALC_ARRAYS:
        if key in msg:
            msg[key] = np.frombuffer(msg[key], "<f4").reshape(-1, width)
    if "values" in msg:
        msg["values"] = np.frombuffer(msg["values"], "<f4")
    return msg


def _root_position(skeleton: dict[str, Any], values: np.ndarray) -> list[float]:
    """The root joint's position, cm: its offset with each position channel replacing its axis (SPEC section 2)."""
    root = skeleton["parents"].index(-1)
    first = sum(len(c) for c in skeleton["channels"][:root])
    pos = [float(v) for v in skeleton["offsets"][root]]
    for k, name in enumerate(skeleton["channels"][root]):
        if name.endswith("position"):
            pos["XYZ".index(name[0])] = float(values[first + k])
    return pos


def _run_example(node: str, folder: Path, port: int, out: Path, *args: str) -> subprocess.Popen[str]:
    # stdout to a file: a pipe nobody reads would stall the example and make it lose messages
    with out.open("w", encoding="utf-8") as f:
        return subprocess.Popen(
            [node, "subscriber.mjs", f"tcp://127.0.0.1:{port}", "--timeout", "20", *args],
            cwd=folder,
            stdout=f,
            stderr=subprocess.PIPE,
            text=True,
        )


def test_node_subscriber_decodes_every_topic_as_python_does(installed: tuple[str, Path], tmp_path: Path) -> None:
    node, folder = installed
    port = free_port()
    with serve_demo(port) as hub, recording(port) as rec:
        rec.wait_for("bvh/", hub)
        as_json = _run_example(node, folder, port, tmp_path / "json.txt", "--json", "--count", "600")
        as_text = _run_example(node, folder, port, tmp_path / "text.txt", "--count", "60")
        for proc in (as_json, as_text):
            _out, err = proc.communicate(timeout=60)
            assert proc.returncode == 0, err
            assert re.search(r"subscriber: (600|60) messages decoded", err), err
    python = {(topic, (d := _python_decode(payload))["seq"]): d for topic, payload in rec.messages}
    skeleton = next(d for (t, _), d in python.items() if t == f"skeleton/{DEMO_ACTOR}")

    decoded = [json.loads(line) for line in (tmp_path / "json.txt").read_text(encoding="utf-8").splitlines()]
    assert len(decoded) == 600
    assert {m["kind"] for m in decoded} == {"skeleton", "bvh", "calc", "status"}
    first_skeleton = next(i for i, m in enumerate(decoded) if m["kind"] == "skeleton")
    assert all(m["kind"] == "status" for m in decoded[:first_skeleton])  # no bvh/ or calc/ before its skeleton
    for m in decoded:
        p = python[m["topic"], m["seq"]]
        assert (m["actor"], m["frame"], m["t"]) == (p["actor"], p["frame"], p["t"])
        assert (int(m["stamp_ns"]), int(m["pub_ns"])) == (p["stamp_ns"], p["pub_ns"])  # all 64 bits: BigInt, not float64
        if m["kind"] == "skeleton":
            for key in ("joints", "parents", "offsets", "channels", "end_sites", "frame_time", "calc_bones", "rotation_order"):
                assert m[key] == p[key], key
        elif m["kind"] == "bvh":
            assert m["epoch"] == p["epoch"]
            assert m["values"] == p["values"].tolist()  # float32 -> float64 exactly, through JSON
            assert m["root"]["joint"] == "Hips" and m["root"]["position"] == _root_position(skeleton, p["values"])
        elif m["kind"] == "calc":
            assert (m["epoch"], m["bones"], m["names"], m["contact"]) == (p["epoch"], p["bones"], skeleton["calc_bones"], p["contact"])
            for key, _width in CALC_ARRAYS:
                assert m[key] == p[key].tolist(), key
            hips = skeleton["calc_bones"].index("Hips")
            assert m["hips"] == {"bone": "Hips", "X": p["X"][hips].tolist(), "Q": p["Q"][hips].tolist()}
        else:
            assert {k: v for k, v in m.items() if k not in ("topic", "kind", "stamp_ns", "pub_ns")} == {
                k: v for k, v in p.items() if k not in ("v", "stamp_ns", "pub_ns")
            }

    # the summary lines: the hip from bvh/ (cm, 2 decimals) and from calc/ (m, N-E-D, 3 decimals) as Python computes them
    lines = (tmp_path / "text.txt").read_text(encoding="utf-8").splitlines()
    assert len(lines) == 60
    checked = set()
    for line in lines:
        topic, seq = line.split(" ")[0], int(line.split(" ")[2].rstrip(":"))
        p = python[topic, seq]
        if hit := re.search(r"Hips at \(([^)]*)\) cm", line):
            shown = [float(v) for v in hit.group(1).split(", ")]
            assert np.allclose(shown, _root_position(skeleton, p["values"]), atol=0.0051), line
            checked.add("bvh")
        elif hit := re.search(r"Hips X \(([^)]*)\) m", line):
            shown = [float(v) for v in hit.group(1).split(", ")]
            assert np.allclose(shown, p["X"][skeleton["calc_bones"].index("Hips")], atol=0.00051), line
            checked.add("calc")
    assert checked == {"bvh", "calc"}

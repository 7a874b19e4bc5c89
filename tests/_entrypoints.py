"""Register test plugins through real entry-point discovery (no pip install).

:func:`make_dist` writes a minimal ``NAME-0.0.dist-info`` (METADATA +
entry_points.txt) under a folder; putting that folder on ``sys.path`` (or
PYTHONPATH for a subprocess) is exactly how an installed distribution is
found by :func:`importlib.metadata.entry_points`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
EXAMPLE = ROOT / "examples" / "plugin-example"

BUILTIN_SOURCES = {"replay", "axis+tcp", "axis+udp", "zmq+tcp", "serial", "usb", "sensors+udp", "hub+udp", "hub+usb"}
"""The built-in source schemes the docs and configs use; each has an example in configs/."""
SCHEME_ALIASES = {"suit+udp": "hub+udp", "suit+usb": "hub+usb"}
"""Further built-in schemes -> the scheme of the same plugin shown above (the suit's capture under its own name)."""
BUILTIN_SINKS = {"zmq+tcp", "osc", "record", "view", "lsl"}

TEST_SOURCES = {"gen": "_genplugin:GenSource"}
TEST_SINKS = {"collect": "_genplugin:CollectSink"}


def make_dist(root: Path, name: str, sources: Mapping[str, str] = {}, sinks: Mapping[str, str] = {}) -> Path:
    """Write ``root/NAME-0.0.dist-info`` declaring the given entry points; returns ``root``."""
    dist = root / f"{name}-0.0.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.0\n", encoding="utf-8")
    lines: list[str] = []
    for group, eps in (("axisbridge.sources", sources), ("axisbridge.sinks", sinks)):
        if eps:
            lines.append(f"[{group}]")
            lines += [f"{k} = {v}" for k, v in eps.items()]
            lines.append("")
    (dist / "entry_points.txt").write_text("\n".join(lines), encoding="utf-8")
    return root


def example_dist(root: Path) -> Path:
    """The example plugin's dist-info, with its entry points read from its own pyproject.toml."""
    import tomllib

    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    sinks = project["entry-points"]["axisbridge.sinks"]
    return make_dist(root, project["name"].replace("-", "_"), sinks=sinks)


def subprocess_env(*paths: Path) -> dict[str, str]:
    """The environment for ``python -m axisbridge`` with ``paths`` in front of PYTHONPATH."""
    env = dict(os.environ)
    extra = [str(p) for p in paths]
    if env.get("PYTHONPATH"):
        extra.append(env["PYTHONPATH"])
    env["PYTHONPATH"] = os.pathsep.join(extra)
    env.pop("AXISBRIDGE_DEBUG", None)
    return env

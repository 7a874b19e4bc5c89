"""The distribution: a wheel built from this tree carries every file an installed axisbridge reads, and its build
warns of nothing (what `pip install .` shows a user)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from _paths import ROOT

SOURCES = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "axisbridge", "plugins", "simulator")
"""What setup.py and pyproject.toml build from."""

DATA = {
    "plugins/sinks/view/static": "axisbridge_plugins/sinks/view/static",  # the live view's page and three.js
    "axisbridge/data": "axisbridge/data",  # the bundled demo take and default config
}
"""Folders of data files in the tree -> where the wheel must carry each of their files."""


def test_the_wheel_carries_the_data_files_and_builds_without_a_warning(tmp_path: Path) -> None:
    # built with this environment's setuptools (no build isolation, no package index), from a copy of the sources
    source = tmp_path / "src"
    source.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build"))
        else:
            shutil.copy2(path, source / name)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-index",
            "--no-build-isolation",
            "-w",
            str(tmp_path / "dist"),
            str(source),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    output = proc.stdout + proc.stderr
    warned = [w for w in ("BuildBackendWarning", "SetuptoolsDeprecationWarning", "would be ignored") if w in output]
    assert not warned, output
    (wheel,) = (tmp_path / "dist").glob("axisbridge-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder, packaged in DATA.items():
        files = [
            p.relative_to(ROOT / folder).as_posix() for p in (ROOT / folder).rglob("*") if p.is_file() and "__pycache__" not in p.parts
        ]
        data = [f for f in files if not f.endswith(".py")]
        assert data, folder
        missing = [f for f in data if f"{packaged}/{f}" not in names]
        assert not missing, (folder, missing)
    for typed in ("axisbridge/py.typed", "axisbridge_plugins/py.typed"):
        assert typed in names
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names), sorted(n for n in names if "dist-info" in n)

"""Shared fixtures: the real BVH files beside the project, a generated Axis Neuron take, a CLI runner."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from axisbridge.model.presets import axis_neuron_skeleton
from axisbridge.take import Take

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT / ".." / "shared" / "data"  # the captures as provided, beside the project
VENDORED_DATA = PROJECT_ROOT / "tests" / "data"  # byte-identical copies (MIT, see tests/data/README.md)
REAL_BVH = ("meredith_walk.bvh", "mixamo_zyx.bvh", "mocapbank_zxy.bvh")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real motion-capture files: ``../shared/data`` beside the project root when it is
    there, else the copies shipped in ``tests/data`` (a clone on its own)."""
    path = (SHARED_DATA if SHARED_DATA.is_dir() else VENDORED_DATA).resolve()
    for name in REAL_BVH:
        assert (path / name).is_file(), f"shared test file missing: {path / name}"
    return path


def make_axis_take(n_frames: int = 120, frame_time: float = 1.0 / 120.0, seed: int = 0, rotation_order: str = "YXZ") -> Take:
    """A smooth random take on the Axis Neuron 59-joint template (cm, degrees).

    Every rotation channel is a sum of two sinusoids (up to about 35 degrees),
    the hip walks forward 1 m/s along north and bobs 2 cm.
    """
    sk = axis_neuron_skeleton(rotation_order=rotation_order, name="generated")
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None] * frame_time
    c = sk.n_channels
    amp = rng.uniform(2.0, 20.0, (2, c))
    freq = rng.uniform(0.3, 2.0, (2, c))
    phase = rng.uniform(0.0, 2 * np.pi, (2, c))
    motion = amp[0] * np.sin(2 * np.pi * freq[0] * t + phase[0]) + amp[1] * np.sin(2 * np.pi * freq[1] * t + phase[1])
    pos = sk.position_columns[0]
    motion[:, pos[0]] = 100.0 * t[:, 0]
    motion[:, pos[1]] = sk.offsets[0, 1] + 2.0 * np.sin(2 * np.pi * 1.8 * t[:, 0])
    motion[:, pos[2]] = 5.0 * np.sin(2 * np.pi * 0.5 * t[:, 0])
    return Take(sk, motion, frame_time, "generated")


@pytest.fixture
def axis_take_factory() -> Callable[..., Take]:
    """:func:`make_axis_take`: ``factory(n_frames=120, frame_time=1/120, seed=0, rotation_order="YXZ")``."""
    return make_axis_take


@pytest.fixture
def axis_take() -> Take:
    """A small generated Axis Neuron take: 59 joints, 180 channels, 120 frames at 120 Hz."""
    return make_axis_take()


CliRunner = Callable[..., subprocess.CompletedProcess[str]]


@pytest.fixture
def run_cli(tmp_path: Path) -> CliRunner:
    """Run ``python -m axisbridge ARGS...`` in ``tmp_path``; returns the completed process (text)."""

    def run(*args: str | os.PathLike[str], timeout: float = 120.0, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        full_env = dict(os.environ)
        full_env.pop("AXISBRIDGE_DEBUG", None)
        if env:
            full_env.update(env)
        return subprocess.run(
            [sys.executable, "-m", "axisbridge", *map(str, args)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=timeout,
            env=full_env,
        )

    return run

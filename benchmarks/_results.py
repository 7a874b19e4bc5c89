"""Machine-readable results of one benchmark run (``--json PATH``; by convention ``benchmarks/results/<script>.json``).

The file holds the command as run, the interpreter, numpy and machine it ran on, the 1-minute load average when the
script started and when it wrote the file, a note on how to read the numbers, and the results themselves, every
number's unit in its key (``_us``, ``_ms``, ``_pct``, ``_deg``, ``_cm``, ``_cm_per_min``, ``_frames_per_s``; counts
and ratios have none). Non-finite numbers are written as ``null``, numpy scalars and arrays as plain numbers and lists.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

LOAD_AT_START = os.getloadavg()[0]
"""The machine's 1-minute load average when the benchmark imported this module (at its start)."""

TIMING_NOTE = (
    "Wall-clock timings on a 2-core machine shared with other jobs: absolute numbers vary with load, by up to "
    "about 40 % between runs; ratios against a peer or floor measured in the same run vary less."
)
DETERMINISTIC_NOTE = (
    "Accuracy numbers (deg, cm, cm/min) are deterministic for the given seeds, modes and takes: a rerun "
    "with the same code and packages gives the same digits. Costs and latencies are wall-clock timings "
    "on a 2-core machine shared with other jobs and vary with load."
)


def add_json_option(parser: argparse.ArgumentParser) -> None:
    """The ``--json PATH`` option every benchmark takes (default off)."""
    default = f"benchmarks/results/{Path(sys.argv[0]).stem}.json"
    parser.add_argument(
        "--json", type=Path, metavar="PATH", help=f"also write the results as JSON to PATH, replacing it (the committed results: {default})"
    )


def command() -> str:
    """The command line that ran this benchmark, from the checkout's root."""
    return shlex.join(["python", f"benchmarks/{Path(sys.argv[0]).name}", *sys.argv[1:]])


def plain(value: Any) -> Any:
    """``value`` with numpy scalars and arrays, tuples and nested containers turned into JSON types; NaN and inf -> None."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


def write_results(path: Path, results: dict[str, Any], note: str, **context: Any) -> None:
    """Write ``results`` with the run's context to ``path`` (JSON), replacing the file in one step.

    ``context``: further facts about the run (a peer's version, the take's size) stored beside the versions.
    The file is written next to ``path`` first and renamed over it, so an interrupted write leaves the old one.
    """
    doc = {
        "benchmark": Path(sys.argv[0]).stem,
        "command": command(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": {"start": LOAD_AT_START, "end": os.getloadavg()[0]},
        **context,
        "note": note,
        "results": results,
    }
    replaced = path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(plain(doc), fh, indent=1, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    print(f"results written to {path}{' (the previous file replaced)' if replaced else ''}", file=sys.stderr)

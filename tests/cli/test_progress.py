"""Progress bars: drawn on a terminal (a real pseudo-terminal as stderr), nothing on a pipe; and convert's memory."""

from __future__ import annotations

import fcntl
import gc
import os
import re
import select
import struct
import subprocess
import sys
import termios
import tracemalloc
from pathlib import Path

import pytest

from axisbridge.cli.convert import convert
from axisbridge.cli.progress import Progress
from axisbridge.data import resolve_demo_token
from axisbridge.formats import streaming

DEMO = Path(resolve_demo_token("@demo"))
BAR = re.compile(r"(\d+)%\|.*?\| *(\d+)/(\d+)")
"""tqdm's bar: ``42%|####      | 420/1000``; groups: percent, count, total."""


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "axisbridge", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("AXISBRIDGE_DEBUG", None)
    env["COLUMNS"] = "120"
    return env


def _on_a_terminal(args: list[str], cwd: Path, timeout: float = 60.0) -> tuple[int, str, str]:
    """Run ``args`` with stderr on a pty slave (120 columns); returns the exit status, stdout and what the master read."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    try:
        proc = subprocess.Popen(args, cwd=cwd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave, env=_env())
        os.close(slave)
        slave = -1
        chunks: list[bytes] = []
        while True:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:  # EIO: the child closed its end
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        out, _ = proc.communicate(timeout=timeout)
        return proc.returncode, out.decode(), b"".join(chunks).decode(errors="replace")
    finally:
        os.close(master)
        if slave >= 0:
            os.close(slave)


def _on_a_pipe(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=60, env=_env(), stdin=subprocess.DEVNULL)


COMMANDS = {
    "convert": (["convert", str(DEMO), "out.calc"], 1064),
    "compare": (["compare", str(DEMO), str(DEMO)], 3),
    "simulate walk": (["simulate", "walk", "--seconds", "1", "--out", "walk.bvh"], 120),
    "simulate sensors": (["simulate", "sensors", "--file", str(DEMO), "--udp", "127.0.0.1:9", "--duration", "0.2"], 24),
    "plot": (["plot", str(DEMO), "--out", "p.png"], 1),
}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_bar_with_its_total_on_a_terminal_and_none_on_a_pipe(tmp_path: Path, command: str) -> None:
    args, total = COMMANDS[command]
    code, _, err = _on_a_terminal(_cli(*args), tmp_path)
    assert code == 0, err
    bars = [(int(count), int(of)) for _, count, of in BAR.findall(err)]
    assert bars, err
    assert {of for _, of in bars} == {total}
    assert all(0 <= count <= total for count, _ in bars)
    assert "\r" in err  # redrawn in place
    for path in tmp_path.iterdir():
        path.unlink()
    proc = _on_a_pipe(_cli(*args), tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not BAR.search(proc.stderr) and "\r" not in proc.stderr and "\x1b" not in proc.stderr


def test_progress_object_draws_only_on_a_terminal() -> None:
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    try:
        with open(slave, "w", closefd=False) as tty:
            with Progress("convert", total=10, unit="frames", stream=tty, interval=0.0) as bar:
                bar.set_stage("writing")
                bar.update(5)
                tty.flush()
                out = ""  # tqdm may write the line in several pieces: read until the redraw with 5/10 is in
                while " 5/10" not in out and select.select([master], [], [], 5.0)[0]:
                    out += os.read(master, 65536).decode(errors="replace")
    finally:
        os.close(master)
        os.close(slave)
    assert "convert: writing" in out and " 5/10" in out and "50%|" in out
    r, w = os.pipe()
    try:
        with open(w, "w", closefd=False) as pipe:
            with Progress("convert", total=10, stream=pipe, interval=0.0) as bar:
                bar.set_stage("writing", 20)
                bar.update(5)
        os.close(w)
        assert os.read(r, 4096) == b""
    finally:
        os.close(r)


def long_bvh(path: Path, frames: int) -> Path:
    """The demo's motion rows repeated to ``frames`` frames (same skeleton and rate)."""
    lines = DEMO.read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("Frames:"))
    rows = [row for row in lines[at + 2 :] if row.strip()]
    with open(path, "w") as fh:
        fh.write("\n".join([*lines[:at], f"Frames: {frames}", lines[at + 1]]) + "\n")
        for start in range(0, frames, len(rows)):
            fh.write("\n".join(rows[: min(len(rows), frames - start)]) + "\n")
    return path


_PEAK = (
    "import resource, subprocess, sys\n"
    "proc = subprocess.run(sys.argv[1:], capture_output=True)\n"
    "sys.stderr.buffer.write(proc.stderr)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"  # kB on Linux: the child's peak
    "raise SystemExit(proc.returncode)\n"
)


def peak_rss_mb(args: list[str], cwd: Path) -> float:
    """Peak resident memory (MB) of the command ``args`` (measured by a fresh parent, so only its own child counts)."""
    proc = subprocess.run([sys.executable, "-c", _PEAK, *args], cwd=cwd, capture_output=True, text=True, timeout=300, env=_env())
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout.split()[-1]) / 1024


def test_convert_memory_is_flat_in_the_take_length(tmp_path: Path) -> None:
    """BVH -> calc of 10 s and of 40 s at 120 Hz: the same peak memory (the whole-take conversion grew ~47 kB a frame)."""
    short = long_bvh(tmp_path / "short.bvh", 1200)
    long = long_bvh(tmp_path / "long.bvh", 4800)
    small = peak_rss_mb(_cli("convert", str(short), "short.calc"), tmp_path)
    large = peak_rss_mb(_cli("convert", str(long), "long.calc"), tmp_path)
    assert large < 200
    assert large - small < 25, (small, large)  # 3600 frames more held whole would be ~170 MB more


# The other streamed pairs, in this process (tracemalloc, numpy's allocations included) with blocks of 64 frames, so
# that takes of 1200 and 2400 frames are many blocks long (and a recording past its first chunk): the peak must not grow
# with the extra 1200 frames, which held whole cost megabytes (the motion 1.7 MB, a 21-bone calc file's values 3.2 MB,
# each a few copies over).
SHORT, LONG = 1200, 2400
BOUND_MB = 1.5
"""The most the longer take's peak may exceed the shorter's."""


def _peak_mb(src: Path, dst: Path) -> float:
    gc.collect()
    tracemalloc.start()
    try:
        convert(src, dst)
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()
        dst.unlink()


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, int], Path]:
    """The demo's motion repeated to SHORT and LONG frames, as BVH and as 21-bone calc files."""
    folder = tmp_path_factory.mktemp("takes")
    out: dict[tuple[str, int], Path] = {}
    for n in (SHORT, LONG):
        out["bvh", n] = long_bvh(folder / f"{n}.bvh", n)
        out["calc", n] = folder / f"{n}.calc"
        convert(out["bvh", n], out["calc", n], bones=21)
    return out


@pytest.mark.parametrize(
    ("src", "out"), [("bvh", "csv"), ("bvh", "bvh"), ("bvh", "mcap"), ("calc", "calc"), ("calc", "csv"), ("calc", "bvh"), ("calc", "mcap")]
)
def test_streamed_convert_memory_does_not_grow_with_the_take(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, takes: dict[tuple[str, int], Path], src: str, out: str
) -> None:
    monkeypatch.setattr(streaming, "BLOCK_FRAMES", 64)
    short = _peak_mb(takes[src, SHORT], tmp_path / f"short.{out}")
    long = _peak_mb(takes[src, LONG], tmp_path / f"long.{out}")
    assert long - short < BOUND_MB, (short, long)

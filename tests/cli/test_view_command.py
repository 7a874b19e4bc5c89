"""``axisbridge view`` and ``serve --view`` on the command line: the missing extra, the start-up line, bad options."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from _sockets import free_port
from conftest import CliRunner

HINT = 'pip install "axisbridge[view]"'


def without_websockets(tmp_path: Path) -> dict[str, str]:
    """An environment in which ``import websockets`` fails, as without the view extra (a package that raises ImportError)."""
    shadow = tmp_path / "no-extra" / "websockets"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("websockets is not installed (test)")\n')
    return {"PYTHONPATH": os.pathsep.join([str(shadow.parent), os.environ.get("PYTHONPATH", "")])}


def test_without_the_extra_both_commands_exit_2_naming_it(run_cli: CliRunner, tmp_path: Path) -> None:
    env = without_websockets(tmp_path)
    for args in (["view", "--duration", "1"], ["serve", "--view", "--duration", "1", "--sink", f"zmq+tcp://127.0.0.1:{free_port()}"]):
        proc = run_cli(*args, env=env, timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and HINT in lines[0], (args, proc.stderr)


def test_serve_view_names_an_all_interfaces_bind(run_cli: CliRunner) -> None:
    port = free_port()
    proc = run_cli(
        "serve",
        "--view",
        "--view-host",
        "0.0.0.0",
        "--view-port",
        str(port),
        "--sink",
        f"zmq+tcp://127.0.0.1:{free_port()}",
        "--duration",
        "0.5",
    )
    assert proc.returncode == 0, proc.stderr
    first = proc.stderr.splitlines()[0]
    assert f"view:http://0.0.0.0:{port}/" in first
    assert f"listening on all interfaces: http://0.0.0.0:{port}" in first


def test_view_says_its_page_and_what_it_shows(run_cli: CliRunner) -> None:
    port, upstream = free_port(), free_port()
    proc = run_cli("view", f"127.0.0.1:{upstream}", "--port", str(port), "--duration", "0.5")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines[0] == f"axisbridge view: http://127.0.0.1:{port}/ shows tcp://127.0.0.1:{upstream} (Ctrl-C stops)"
    assert lines[-1] == "axisbridge view: stopped: received 0 messages"


def test_bad_view_options_exit_2_in_one_line(run_cli: CliRunner) -> None:
    for args, key in ((["view", "--port", "70000"], "--port"), (["serve", "--view", "--view-port", "-1"], "--view-port")):
        proc = run_cli(*args, "--duration", "0.5")
        assert proc.returncode == 2, (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and key in proc.stderr, proc.stderr
    port = free_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        proc = run_cli("view", "--port", str(port), "--duration", "0.5")
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1 and f"http://127.0.0.1:{port}/" in proc.stderr, proc.stderr

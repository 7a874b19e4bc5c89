"""A real ``axisbridge serve`` subprocess publishing the bundled demo, and a plain pyzmq subscriber recording what it sends.

For the tests of the client examples (``examples/``): the subscriber keeps
the raw ``[topic, payload]`` frames so a test decodes them itself with
msgpack and numpy, as any Python client would.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import zmq

DEMO_ACTOR = "demo_walk"
"""The actor name of the bundled demo take (from its file name)."""


@contextlib.contextmanager
def serve_demo(port: int, *args: str, duration: float = 120.0) -> Iterator[subprocess.Popen[str]]:
    """Run ``axisbridge serve`` (the embedded demo source, looped) with one ZeroMQ sink on 127.0.0.1:``port`` plus ``args``.

    Stops it with SIGTERM on exit and checks that it then exits 0; its stderr
    is in the assertion message otherwise.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "axisbridge", "serve", "--sink", f"zmq+tcp://127.0.0.1:{port}", *args, "--duration", str(duration)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
        _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, f"axisbridge serve exited {proc.returncode}: {err}"


class Recorder:
    """A SUB socket on a thread, subscribed to every topic, keeping each ``(topic, payload)`` as received."""

    def __init__(self, endpoint: str) -> None:
        self.messages: list[tuple[str, bytes]] = []
        self._ctx = zmq.Context()
        self._sock = self._ctx.socket(zmq.SUB)
        self._sock.setsockopt(zmq.SUBSCRIBE, b"")
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.RCVHWM, 0)  # no limit: the recorder must see every message the examples see
        self._sock.connect(endpoint)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._sock.poll(50):
                topic, payload = self._sock.recv_multipart()
                self.messages.append((topic.decode(), payload))

    def wait_for(self, prefix: str, proc: subprocess.Popen[str], timeout: float = 30.0) -> None:
        """Return once a message whose topic starts with ``prefix`` has arrived; fail if the hub exits or ``timeout`` s pass."""
        end = time.monotonic() + timeout
        while not any(t.startswith(prefix) for t, _ in list(self.messages)):
            assert proc.poll() is None, f"axisbridge serve exited {proc.returncode}"
            assert time.monotonic() < end, f"no {prefix!r} message from the hub within {timeout} s"
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self._sock.close()
        self._ctx.term()


@contextlib.contextmanager
def recording(port: int) -> Iterator[Recorder]:
    """A :class:`Recorder` connected to ``tcp://127.0.0.1:port``, closed on exit."""
    rec = Recorder(f"tcp://127.0.0.1:{port}")
    try:
        yield rec
    finally:
        rec.close()

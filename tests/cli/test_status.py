"""The terminal status line: its text and its redraw rule."""

from __future__ import annotations

import io

import pytest

from axisbridge.cli.status import StatusLine, render_status

STATUS = {
    "fps": {"alice": 119.96, "bob": 60.0},
    "dropped": {"zmq+tcp://127.0.0.1:7100": 0, "osc": 12},
    "sources": {"replay:walk.bvh": "streaming"},
    "sinks": {"zmq+tcp://127.0.0.1:7100": {"subscribers": 2, "errors": 0}, "osc": {"errors": 3}},
}


def test_render_lists_actors_sinks_and_sources() -> None:
    line = render_status(STATUS)
    assert line == (
        "alice 120.0 fps, bob 60.0 fps | zmq+tcp://127.0.0.1:7100 2 subs 0 dropped | osc 12 dropped 3 errors | replay:walk.bvh streaming"
    )
    assert render_status({}) == "no actors yet"


def test_redrawn_in_place_at_most_max_rate(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "300")
    out = io.StringIO()
    line = StatusLine(out, max_rate=0, enabled=True)  # 0: no rate limit
    line.update(STATUS)
    line.update({**STATUS, "fps": {"a": 1.0}})
    text = out.getvalue()
    assert text.startswith("\ralice 120.0 fps") and text.count("\r") == 2
    second = text.split("\r")[2]
    assert len(second) >= len(text.split("\r")[1])  # padded over the longer previous line
    line.close()
    assert out.getvalue().endswith("\n")
    slow = StatusLine(io.StringIO(), max_rate=0.5, enabled=True)
    for _ in range(5):
        slow.update(STATUS)
    assert slow.drawn == 1


def test_disabled_when_not_a_tty() -> None:
    out = io.StringIO()  # isatty() is False
    line = StatusLine(out)
    line.update(STATUS)
    line.close()
    assert out.getvalue() == "" and not line.enabled


def test_truncated_to_the_terminal_width(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COLUMNS", "40")
    out = io.StringIO()
    StatusLine(out, max_rate=0, enabled=True).update(STATUS)
    assert len(out.getvalue()) == 1 + 39

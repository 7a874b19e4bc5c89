"""An example axisbridge sink: appends one JSON line per frame to a file.

URI ``example-jsonl:PATH?every=N`` or TOML::

    [[sinks]]
    type = "example-jsonl"
    path = "frames.jsonl"
    every = 1            # write every Nth frame

Each line: ``{"actor", "frame", "t", "stamp_ns", "hips": [x, y, z cm, 3 angles deg],
"topics": [...]}``. The hub calls :meth:`publish` from this sink's own queue,
so a slow disk only ever drops this sink's frames.
"""

from __future__ import annotations

import json
from typing import IO, Any

from axisbridge.errors import ConfigError
from axisbridge.model import Publication
from axisbridge.plugin import Option, Sink

__all__ = ["JsonlSink"]


class JsonlSink(Sink):
    """Append one JSON object per source frame to ``path``."""

    OPTIONS = {
        "path": Option(str, required=True, help="the file to append JSON lines to"),
        "every": Option(int, 1, help="write every Nth frame", minimum=1),
    }
    queue_size = 512

    def __init__(self, path: str, every: int = 1) -> None:
        if not path:
            raise ConfigError("expected a file path, e.g. example-jsonl:frames.jsonl", key="path")
        self.path = path
        self.every = every
        self.name = f"example-jsonl:{path}"
        self.lines = 0
        self._seen = 0
        self._file: IO[str] | None = None

    async def start(self) -> None:
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in stop()

    async def publish(self, publication: Publication) -> None:
        frame = publication.frame
        if frame is None or self._file is None:  # a status tick
            return
        self._seen += 1
        if (self._seen - 1) % self.every:
            return
        hips = [] if frame.values is None else [round(float(v), 4) for v in frame.values[:6]]
        record = {
            "actor": frame.actor,
            "frame": frame.frame,
            "t": frame.t,
            "stamp_ns": frame.stamp_ns,
            "hips": hips,
            "topics": [m.topic for m in publication.messages],
        }
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        self.lines += 1

    async def stop(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def stats(self) -> dict[str, Any]:
        return {"lines": self.lines}

"""Recording sink ``record:PATH.mcap``: every message to an MCAP file (CONTRACT.md "Recordings").

Payloads are byte-identical to the ZeroMQ ones (the hub's body finished
with ``pub_ns`` when this sink takes it), log time = ``stamp_ns``. The file
is written by a writer thread so compression and disk stalls never hold up
the event loop; chunks are closed at least every ``flush_interval`` seconds,
also when no message arrives, so a killed recorder loses at most that much.

An existing file is not replaced unless ``overwrite`` is set (the CLI checks
before the run starts; the file is created exclusively in any case). When a
write fails (a full disk) the recording is closed with every message written
so far and a summary, the sink says so in one line and sets
:attr:`~axisbridge.plugin.base.Plugin.failed`: the hub feeds it no more.
"""

from __future__ import annotations

import asyncio
import logging
import os
import queue
import threading
import time
from typing import Any, ClassVar

from axisbridge.errors import ConfigError, RecordingError, RecordingWriteError
from axisbridge.formats.mcap import RecordingWriter
from axisbridge.model.messages import Publication
from axisbridge.plugin.base import Sink
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import split_uri
from axisbridge.protocols.payload import finish

__all__ = ["RecordSink"]

log = logging.getLogger(__name__)

_Item = tuple[str, bytes, int, int]  # topic, payload, log_time_ns, publish_time_ns


class RecordSink(Sink):
    """Write every publication's messages to an MCAP recording."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "path": Option(str, None, "the .mcap file to write", required=True),
        "overwrite": Option(bool, False, "replace the file if it exists (default: refuse to start)"),
        "flush_interval": Option(float, 1.0, "seconds between chunk flushes (at most this much is lost on a kill)", minimum=0.01),
        "backlog": Option(int, 65536, "messages the writer thread may lag behind before new ones are dropped", minimum=16),
    }

    queue_size = 1024

    def __init__(self, path: str, overwrite: bool = False, flush_interval: float = 1.0, backlog: int = 65536) -> None:
        if not path:
            raise ConfigError("record: needs a file path, e.g. record:session.mcap", key="path")
        if not path.lower().endswith(".mcap"):
            raise ConfigError(f"{path!r} must end in .mcap", key="path")
        self.path = os.path.expanduser(path)
        self.name = f"record:{path}"
        self.overwrite = bool(overwrite)
        self.flush_interval = float(flush_interval)
        self._queue: queue.Queue[_Item | None] = queue.Queue(maxsize=backlog)
        self._thread: threading.Thread | None = None
        self._writer: RecordingWriter | None = None
        self._error: BaseException | None = None
        self.written = 0
        self.dropped = 0
        self.lost = 0  # messages taken but not in the file: queued when the recording failed, or in its last chunk

    @property
    def output_paths(self) -> tuple[str, ...]:
        return (self.path,)

    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        return {"path": rest, **query}

    async def start(self) -> None:
        self._writer = RecordingWriter(self.path, flush_interval=self.flush_interval, overwrite=self.overwrite)
        self._thread = threading.Thread(target=self._run, name=f"record {self.path}", daemon=True)
        self._thread.start()
        log.info("recording to %s", self.path)

    def _run(self) -> None:
        writer = self._writer
        assert writer is not None
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self.flush_interval)
                except queue.Empty:
                    writer.flush()
                    continue
                if item is None:
                    break
                writer.write_payload(*item)
                self.written += 1
        except RecordingWriteError as err:  # the writer has closed the file with what it holds
            self._failed(err)
            while self._queue.get() is not None:  # what is still queued is lost, until stop() says the end
                self.lost += 1
        except (OSError, RecordingError) as err:
            self._error = err
            log.error("%s: recording stopped: %s", self.path, err)
        finally:
            try:
                writer.close()
            except RecordingWriteError as err:  # the summary did not fit: closed as well as it could be
                self._failed(err)
            except (OSError, RecordingError) as err:
                self._error = self._error or err
                log.error("%s: closing the recording failed: %s", self.path, err)

    def _failed(self, err: RecordingWriteError) -> None:
        self.written, self.lost = err.kept, err.lost
        self._error = self.failed = err
        log.error("%s", err)

    async def publish(self, publication: Publication) -> None:
        if self.failed is not None:
            raise self.failed
        if self._error is not None:
            raise RecordingError(f"recording failed: {self._error}", self.path)
        if self._thread is None:
            raise RuntimeError(f"{self.name}: publish() before start()")
        for message in publication.messages:
            pub_ns = time.time_ns()
            try:
                self._queue.put_nowait((message.topic, finish(message.body, pub_ns), message.stamp_ns, pub_ns))
            except queue.Full:
                self.dropped += 1

    async def stop(self) -> None:
        if self._thread is None:
            return
        await asyncio.to_thread(self._queue.put, None)
        await asyncio.to_thread(self._thread.join)
        self._thread = None
        if self._error is not None and self.failed is None:
            log.error("%s: the recording may be incomplete: %s", self.path, self._error)

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {"written": self.written, "dropped": self.dropped, "backlog": self._queue.qsize(), "lost": self.lost}
        if self.failed is not None:
            out["failed"] = str(self.failed)
        return out

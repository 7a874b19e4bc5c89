"""Progress bars for long CLI jobs (``tqdm``), drawn on stderr only when it is a terminal.

Usage::

    with Progress("convert", total=take.n_frames, unit="frames") as bar:
        bar.set_stage("writing")                     # a new stage: its name shown, the count reset
        write_bvh(take, out, progress=bar.update)    # update(done) with a running count
        bar.advance(10)                              # or add to the count

Nothing is printed when the stream is not a TTY (pipes, logs, tests), so
callers use it unconditionally; the bar's line is cleared when it closes, so
the lines a command prints afterwards stand alone.
"""

from __future__ import annotations

import sys
from types import TracebackType
from typing import TextIO

from tqdm import tqdm

__all__ = ["Progress"]


class Progress:
    """One bar: ``label: stage  42%|####      | 4200/10000 [00:03<00:04, 1200.00frames/s]``.

    ``interval``: the least seconds between redraws (tqdm's ``mininterval``).
    """

    def __init__(self, label: str, total: int | None = None, unit: str = "", stream: TextIO | None = None, interval: float = 0.1) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(isatty and isatty())
        self.done = 0
        self.stage = ""
        self._bar = tqdm(
            total=total,
            desc=label,
            unit=f" {unit}" if unit else "it",
            file=self.stream,
            disable=not self.enabled,
            mininterval=interval,
            miniters=1,
            leave=False,
            dynamic_ncols=True,
        )

    @property
    def total(self) -> int | None:
        total = self._bar.total
        return None if total is None else int(total)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def set_stage(self, stage: str, total: int | None = None) -> None:
        """Start a new stage (e.g. ``"reading"``, ``"writing"``), resetting the count (and the total, when given)."""
        self.stage = stage
        self.done = 0
        if self.enabled:
            self._bar.set_description_str(f"{self.label}: {stage}" if stage else self.label, refresh=False)
            self._bar.reset(total=self._bar.total if total is None else total)

    def stage_name(self, stage: str) -> None:
        """Name what is being done now, keeping the count (steps of one bar)."""
        self.stage = stage
        if self.enabled:
            self._bar.set_description_str(f"{self.label}: {stage}" if stage else self.label)

    def update(self, done: int) -> None:
        """Set the running count (the signature the writers' ``progress=`` callbacks use)."""
        done = int(done)
        step, self.done = done - self.done, done
        if self.enabled and step:
            self._bar.update(step)

    def advance(self, n: int = 1) -> None:
        """Add ``n`` to the count."""
        self.update(self.done + n)

    def close(self) -> None:
        """Clear the bar's line (if anything was drawn)."""
        self._bar.close()

"""BVH files: read and write a :class:`~axisbridge.take.Take`.

Reading accepts any hierarchy (several ROOTs too), any channel order per
joint, 0 to 6 channels per joint (a joint without a ``CHANNELS`` line has 0),
End Sites, CRLF or LF line ends, tabs, trailing spaces, blank lines, several
spaces, exponents (``1e-5``) and ``{`` on the ``JOINT`` line. Channel names
are matched case-insensitively and stored as ``Xrotation`` etc.

The MOTION text is parsed in chunks of whole lines by a vectorised parser
(:func:`~axisbridge.formats._table.parse_table`: no Python loop per value,
each value bit for bit Python's ``float()`` of its token); what it cannot
vouch for goes to numpy's text parser and a line-by-line scan, which names
the offending line. :func:`read_bvh` fills one float64 array; a streaming
reader (:class:`BvhReader`, ``convert``) holds one block of frames at a
time, whatever the take's length.

Errors are :class:`~axisbridge.errors.BvhFormatError` with ``path:line``.
Our choices where the format is silent: more motion rows than ``Frames:``
declares is an error (the file is inconsistent; fix the count), as are fewer;
values must be finite numbers; a joint has at most one End Site. Sizes are
checked before anything is built for them: at most
:data:`~axisbridge.limits.MAX_JOINTS` joints, 6 channels per joint, a
``Frames:`` count checked against the rows read (against the line ends
after the header when there are no channels), header lines of at most
:data:`~axisbridge.formats._text.MAX_LINE_BYTES`. Parsing is linear in the
file size.

Writing reproduces the hierarchy, channel lists and numbers exactly. Each
motion column is written with the fewest decimals (at most 9) that reproduce
all its values, raised to the count most columns need (so a column of zeros
prints ``0.0000`` like its neighbours): after a read, that is the file's own
precision, and the motion text comes out token for token as it was. Columns
that no fixed precision reproduces are written as the shortest round-trip
``repr``; offsets share one precision found the same way. A fixed
``precision`` rounds instead.
Joints are written depth-first; if the skeleton's joint order is not
depth-first, the motion columns are permuted to match.
"""

from __future__ import annotations

import io
import math
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO

import numpy as np

from axisbridge.errors import BvhFormatError, SkeletonMismatchError
from axisbridge.formats._files import create
from axisbridge.formats._table import parse_table
from axisbridge.formats._text import MAX_LINE_BYTES, Lines, bad_number, decimals_for, format_numbers, write_rows
from axisbridge.limits import MAX_CHANNELS_PER_JOINT, MAX_JOINTS
from axisbridge.model.skeleton import CHANNEL_NAMES, Skeleton
from axisbridge.take import Take

__all__ = ["read_bvh", "parse_bvh", "write_bvh", "format_bvh", "BvhReader", "BLOCK_FRAMES", "bvh_header_lines", "depth_first_columns"]


_CHANNEL_BY_KEY = {c.lower(): c for c in CHANNEL_NAMES}


def _floats(tokens: list[str], lines: Lines, what: str) -> list[float]:
    out = []
    for t in tokens:
        try:
            v = float(t)
        except ValueError:
            raise lines.error(f"{what}: {t!r} is not a number") from None
        if not math.isfinite(v):
            raise lines.error(f"{what}: {t!r} is not a finite number")
        out.append(v)
    return out


class _Header:
    """The parsed HIERARCHY and the MOTION preamble."""

    def __init__(self) -> None:
        self.joints: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[list[float] | None] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_sites: dict[str, list[float]] = {}
        self.frames = 0
        self.frames_line = 0
        self.frame_time = 0.0


def _parse_header(lines: Lines) -> _Header:
    """Read lines up to and including ``Frame Time:``; the stream is left at the first motion row."""
    _expect_hierarchy(lines)
    h = _HierarchyReader(lines).read()
    _read_motion_header(lines, h)
    return h


def _next_nonblank(lines: Lines) -> str | None:
    """The next line that holds more than white space, None at the end of the file."""
    line = lines.next()
    while line is not None and not line.strip():
        line = lines.next()
    return line


def _expect_hierarchy(lines: Lines) -> None:
    """The first line that is not blank must be ``HIERARCHY`` (anything may follow on it)."""
    line = _next_nonblank(lines)
    if line is None:
        raise BvhFormatError("empty file: expected HIERARCHY", lines.path)
    if line.split()[0].upper() != "HIERARCHY":
        raise lines.error(f"expected HIERARCHY, found {line.strip()[:40]!r}")


_Block = tuple[int, int]
"""An open ``{`` block: (joint index, or -1 for an End Site; the line that declared it)."""


class _HierarchyReader:
    """Reads the lines after ``HIERARCHY`` up to ``MOTION`` into a :class:`_Header`, one step per keyword.

    Each line's first word (case-insensitive) picks its step; every step
    checks the line against the blocks open so far and raises
    :class:`~axisbridge.errors.BvhFormatError` at that line when it does not fit.
    """

    def __init__(self, lines: Lines) -> None:
        self.lines = lines
        self.h = _Header()
        self.stack: list[_Block] = []  # the open blocks, innermost last
        self.pending: _Block | None = None  # a ROOT / JOINT / End Site whose '{' is still to come
        self.end_site_of: dict[int, int] = {}  # joint index -> line of its End Site, to refuse a second one
        self.end_offset: list[float] | None = None  # the OFFSET of the End Site being read
        self.end_owner = -1  # the joint whose End Site is being read
        self.seen: set[str] = set()  # the joint names so far, for one lookup per joint
        self.steps: dict[str, Callable[[list[str], str], None]] = {
            "ROOT": self._root,
            "JOINT": self._joint,
            "END": self._end_site,
            "{": self._open,
            "}": self._close,
            "OFFSET": self._offset,
            "CHANNELS": self._channels,
            "HIERARCHY": self._second_hierarchy,
        }

    def read(self) -> _Header:
        """Hand every line up to ``MOTION`` to its step; check at ``MOTION`` that the hierarchy is whole."""
        lines, steps = self.lines, self.steps
        while True:
            line = lines.next()
            if line is None:
                raise BvhFormatError("missing MOTION section: the file ends inside HIERARCHY", lines.path, lines.number)
            tok = line.split()
            if not tok:
                continue
            key = tok[0].upper()
            if self.pending is not None and key != "{":
                raise lines.error(f"expected '{{' after the joint declared on line {self.pending[1]}, found {tok[0]!r}")
            if key == "MOTION":
                self._motion()
                return self.h
            step = steps.get(key)
            if step is None:
                raise lines.error(
                    f"unexpected {tok[0][:40]!r} in HIERARCHY (expected ROOT, JOINT, End Site, OFFSET, CHANNELS, braces or MOTION)"
                )
            step(tok, line)

    def _begin(self, block: _Block, tok: list[str]) -> None:
        """Open ``block`` now when its line ends in ``{``, else expect ``{`` on the next line."""
        if tok[-1] == "{":
            self.stack.append(block)
        else:
            self.pending = block

    def _root(self, tok: list[str], line: str) -> None:
        """``ROOT name``: a joint without a parent, outside every block."""
        if self.stack:
            raise self.lines.error("ROOT inside another joint (unbalanced braces?)")
        self._declare(tok, -1)

    def _joint(self, tok: list[str], line: str) -> None:
        """``JOINT name``: a child of the joint whose block is open."""
        parent = self.stack[-1][0] if self.stack else -1  # -1: outside every block, or in an End Site
        if parent < 0:
            raise self.lines.error("JOINT outside a joint's braces" if not self.stack else "JOINT inside an End Site")
        self._declare(tok, parent)

    def _declare(self, tok: list[str], parent: int) -> None:
        """Add the joint named by the words after the keyword (a ``{`` at the end of the line opens its block)."""
        h, lines = self.h, self.lines
        name = " ".join(tok[1:-1] if tok[-1] == "{" else tok[1:])
        if not name:
            raise lines.error(f"{tok[0]} without a name")
        if name in self.seen:
            raise lines.error(f"duplicate joint name {name!r} (first on an earlier line)")
        if len(h.joints) >= MAX_JOINTS:
            raise lines.error(f"more than {MAX_JOINTS} joints")
        self.seen.add(name)
        h.joints.append(name)
        h.parents.append(parent)
        h.offsets.append(None)
        h.channels.append(())
        self._begin((len(h.joints) - 1, lines.number), tok)

    def _end_site(self, tok: list[str], line: str) -> None:
        """``End Site``: the end point of the joint whose block is open; one per joint."""
        lines = self.lines
        if len(tok) < 2 or tok[1].upper() != "SITE":
            raise lines.error(f"expected 'End Site', found {line.strip()[:40]!r}")
        owner = self.stack[-1][0] if self.stack else -1
        if owner < 0:
            raise lines.error("End Site outside a joint's braces")
        if owner in self.end_site_of:
            raise lines.error(
                f"joint {self.h.joints[owner]!r} has a second End Site (first on line {self.end_site_of[owner]}); one per joint is supported"
            )
        self.end_site_of[owner] = lines.number
        self.end_owner = owner
        self.end_offset = None
        self._begin((-1, lines.number), tok)

    def _open(self, tok: list[str], line: str) -> None:
        """``{``: opens the block of the ROOT, JOINT or End Site declared on the line before."""
        if self.pending is None:
            raise self.lines.error("'{' without a ROOT, JOINT or End Site before it")
        self.stack.append(self.pending)
        self.pending = None

    def _close(self, tok: list[str], line: str) -> None:
        """``}``: closes the innermost block, which must have had its OFFSET."""
        lines, h = self.lines, self.h
        if not self.stack:
            raise lines.error("unbalanced braces: '}' without a matching '{'")
        j, opened = self.stack.pop()
        if j < 0:
            if self.end_offset is None:
                raise lines.error(f"End Site opened on line {opened} has no OFFSET")
            h.end_sites[h.joints[self.end_owner]] = self.end_offset
        elif h.offsets[j] is None:
            raise lines.error(f"joint {h.joints[j]!r} (line {opened}) has no OFFSET")

    def _offset(self, tok: list[str], line: str) -> None:
        """``OFFSET x y z``: the open joint's offset from its parent, or the End Site's from its joint (cm)."""
        lines, h = self.lines, self.h
        if not self.stack:
            raise lines.error("OFFSET outside a joint's braces")
        if len(tok) != 4:
            raise lines.error(f"OFFSET needs 3 numbers (x y z in cm), found {len(tok) - 1}")
        values = _offset_values(tok, lines)
        j = self.stack[-1][0]
        if j < 0:
            self.end_offset = values
        elif h.offsets[j] is not None:
            raise lines.error(f"joint {h.joints[j]!r} has a second OFFSET")
        else:
            h.offsets[j] = values

    def _channels(self, tok: list[str], line: str) -> None:
        """``CHANNELS n name...``: the open joint's motion columns, in file order."""
        lines, h = self.lines, self.h
        j = self.stack[-1][0] if self.stack else -1
        if j < 0:
            raise lines.error("CHANNELS outside a joint (End Sites have no channels)")
        if h.channels[j]:
            raise lines.error(f"joint {h.joints[j]!r} has a second CHANNELS line")
        if len(tok) < 2:
            raise lines.error("CHANNELS needs a count, then that many channel names")
        try:
            n = int(tok[1])
        except ValueError:
            raise lines.error(f"CHANNELS count {tok[1]!r} is not an integer") from None
        names = tok[2:]
        if n < 0 or n > MAX_CHANNELS_PER_JOINT:
            raise lines.error(f"CHANNELS count {n} must be 0 to {MAX_CHANNELS_PER_JOINT}")
        if len(names) != n:
            raise lines.error(f"CHANNELS {n} is followed by {len(names)} channel names")
        h.channels[j] = _channel_names(names, lines)

    def _motion(self) -> None:
        """``MOTION``: every block must be closed and at least one joint declared."""
        lines = self.lines
        if self.stack:
            j, opened = self.stack[-1]
            what = "End Site" if j < 0 else f"joint {self.h.joints[j]!r}"
            raise lines.error(f"unbalanced braces: MOTION reached but the {what} opened on line {opened} is not closed")
        if not self.h.joints:
            raise lines.error("MOTION before any ROOT: the hierarchy is empty")

    def _second_hierarchy(self, tok: list[str], line: str) -> None:
        """A second ``HIERARCHY`` line is an error."""
        raise self.lines.error("second HIERARCHY line")


def _offset_values(tok: list[str], lines: Lines) -> list[float]:
    """The three numbers of an ``OFFSET`` line (``tok`` holds the keyword and three words); :func:`_floats` names a bad one."""
    try:
        values = [float(tok[1]), float(tok[2]), float(tok[3])]
    except ValueError:
        values = []
    if values and math.isfinite(values[0] + values[1] + values[2]):
        return values
    return _floats(tok[1:], lines, "OFFSET")  # raises, or returns the values when only their sum overflowed


_KNOWN_CHANNEL_LISTS: dict[tuple[str, ...], tuple[str, ...]] = {}
"""Channel lists already checked, as written -> as stored (a file repeats a few; at most 256 kept)."""


def _channel_names(names: list[str], lines: Lines) -> tuple[str, ...]:
    """Channel names, matched case-insensitively, as ``Xposition`` ... ``Zrotation``; each at most once."""
    written = tuple(names)
    known = _KNOWN_CHANNEL_LISTS.get(written)
    if known is not None:
        return known
    chans: list[str] = []
    for c in names:
        std = _CHANNEL_BY_KEY.get(c.lower())
        if std is None:
            raise lines.error(f"unknown channel {c!r} (expected Xposition..Zposition or Xrotation..Zrotation)")
        if std in chans:
            raise lines.error(f"channel {std} repeated")
        chans.append(std)
    if len(_KNOWN_CHANNEL_LISTS) < 256:
        _KNOWN_CHANNEL_LISTS[written] = tuple(chans)
    return tuple(chans)


def _read_motion_header(lines: Lines, h: _Header) -> None:
    """``Frames: n`` and ``Frame Time: seconds`` after MOTION (both lines are read before either value is checked)."""
    frames_text, h.frames_line = _preamble_value(lines, "Frames")
    frame_time_text, _ = _preamble_value(lines, "Frame Time")
    h.frames = _frame_count(frames_text, lines, h.frames_line)
    h.frame_time = _frame_time(frame_time_text, lines)


def _frame_count(text: str, lines: Lines, line: int) -> int:
    """The ``Frames:`` value: a whole number of at least 0."""
    try:
        frames = int(text)
    except ValueError:
        raise lines.error(f"Frames: {text!r} is not a whole number", line) from None
    if frames < 0:
        raise lines.error(f"Frames: {frames} is negative", line)
    return frames


def _frame_time(text: str, lines: Lines) -> float:
    """The ``Frame Time:`` value: a finite number of seconds above 0 (errors name the current line)."""
    try:
        ft = float(text)
    except ValueError:
        raise lines.error(f"Frame Time: {text!r} is not a number of seconds") from None
    if not (math.isfinite(ft) and ft > 0):
        raise lines.error(f"Frame Time: {text} must be a positive number of seconds")
    return ft


def _preamble_value(lines: Lines, label: str) -> tuple[str, int]:
    """The value after ``label:`` on the next line that is not blank, and that line's number."""
    line = _next_nonblank(lines)
    if line is None:
        raise BvhFormatError(f"file ends after MOTION: expected '{label}:'", lines.path, lines.number)
    text = line.strip()
    if not text.lower().startswith(label.lower()):
        raise lines.error(f"expected '{label}:' after MOTION, found {text[:40]!r}")
    rest = text[len(label) :].lstrip()
    if not rest.startswith(":"):
        raise lines.error(f"expected '{label}:' after MOTION, found {text[:40]!r}")
    value = rest[1:].strip()
    if not value:
        raise lines.error(f"'{label}:' has no value")
    return value, lines.number


def _diagnose_motion(
    rows: Iterable[str | bytes], first_line: int, h: _Header, n_channels: int, path: str | None, count: int = 0
) -> tuple[BvhFormatError | None, int, int]:
    """Scan motion rows one by one to name the first bad line (error path only).

    ``first_line``: the line number of the first row; ``count``: the frames before it. Returns the fault (None if
    every row is good) with the frame count and the last line number reached. None happens when the fast parser
    split lines where a row-by-row reading does not (``\\r\\r\\n``, a file converted to CRLF twice): the caller then
    takes the rows as read here.
    """
    number = first_line - 1
    for raw in rows:
        number += 1
        line = raw.decode("latin-1") if isinstance(raw, bytes) else raw
        tok = line.split()
        if not tok:
            continue
        count += 1
        if count > h.frames:
            return (
                BvhFormatError(f"more motion rows than 'Frames: {h.frames}' (line {h.frames_line}) declares", path, number),
                count,
                number,
            )
        if len(tok) != n_channels:
            few = "too few" if len(tok) < n_channels else "too many"
            fault = BvhFormatError(f"frame {count} has {len(tok)} values ({few}): the hierarchy has {n_channels} channels", path, number)
            return fault, count, number
        why = bad_number(tok)
        if why is not None:
            return BvhFormatError(f"frame {count}, {why}", path, number), count, number
    return None, count, number


def _short_motion(h: _Header, count: int, path: str | None, number: int) -> BvhFormatError:
    """The error for motion that ends after ``count`` of the declared frames (``number``: the file's last line)."""
    return BvhFormatError(
        f"motion ends after {count} frames but 'Frames: {h.frames}' (line {h.frames_line}) declares {h.frames}", path, number
    )


def _check_frame_count(h: _Header, n_channels: int, remaining: int, path: str | None) -> None:
    """Refuse a ``Frames:`` count of a hierarchy without channels that the rest of the file cannot hold.

    Without channels nothing bounds the count but the line ends: each frame is one (the last may lack it). With
    channels the motion rows themselves are counted against it (:func:`_diagnose_motion` names the line).
    """
    if n_channels == 0 and h.frames > remaining + 1:
        raise BvhFormatError(
            f"'Frames: {h.frames}' but the hierarchy has no channels and the file has {remaining} bytes "
            "(one line end per frame) after the header",
            path,
            h.frames_line,
        )


def _skeleton(h: _Header, path: str | None, name: str) -> Skeleton:
    try:
        return Skeleton(
            tuple(h.joints),
            tuple(h.parents),
            np.array(h.offsets, dtype=np.float64).reshape(-1, 3),
            tuple(h.channels),
            {k: np.array(v) for k, v in h.end_sites.items()},
            name,
        )
    except SkeletonMismatchError as err:
        raise BvhFormatError(str(err), path) from None


MOTION_CHUNK_BYTES = 1 << 18
"""Motion text parsed at a time (whole lines): large enough that numpy's per-call cost is spread over many
values, small enough that the parser's temporaries (about 10 bytes a byte of text) stay in the caches."""


def _motion_chunks(fh: IO[bytes], first_line: int, path: str | None) -> Iterator[tuple[bytes, int]]:
    """Whole lines of the motion text, about :data:`MOTION_CHUNK_BYTES` at a time, each with its first line's number.

    A line longer than :data:`~axisbridge.formats._text.MAX_LINE_BYTES` is an error (no motion row is that long).
    """
    number = first_line
    while True:
        chunk = fh.read(MOTION_CHUNK_BYTES)
        if not chunk:
            return
        if not chunk.endswith(b"\n"):
            rest = fh.readline(MAX_LINE_BYTES + 1)
            if len(rest) > MAX_LINE_BYTES:
                raise BvhFormatError(f"motion line longer than {MAX_LINE_BYTES} bytes", path, number + chunk.count(b"\n"))
            chunk += rest
        yield chunk, number
        number += chunk.count(b"\n") + (not chunk.endswith(b"\n"))


def _parse_rows(chunk: bytes, first_line: int, count: int, h: _Header, n_channels: int, path: str | None) -> np.ndarray:
    """The (frames, channels) values of the motion lines in ``chunk`` (blank ones skipped), ``count`` frames read before.

    :func:`~axisbridge.formats._table.parse_table` does the common text (each value bit for bit Python's
    ``float()``); what it cannot vouch for goes to :func:`_parse_lines`, which names the line at fault.
    """
    motion = parse_table(chunk, n_channels)
    if motion is not None and count + motion.shape[0] <= h.frames:
        return motion
    return _parse_lines(io.BytesIO(chunk).readlines(), first_line, count, h, n_channels, path)


def _parse_lines(raw: list[bytes], first_line: int, count: int, h: _Header, n_channels: int, path: str | None) -> np.ndarray:
    """The exact path of :func:`_parse_rows`: numpy's text parser, then a row-by-row scan when that fails, to name the line."""
    motion: np.ndarray | None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # numpy's "input contained no data"
            motion = np.loadtxt(raw, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:  # ragged rows, non-numbers; includes UnicodeDecodeError
        motion = None
    if motion is not None and motion.size == 0:
        motion = np.zeros((0, n_channels))
    if motion is None or motion.shape[1] != n_channels or count + motion.shape[0] > h.frames or not np.isfinite(motion).all():
        fault, _, _ = _diagnose_motion(raw, first_line, h, n_channels, path, count)
        if fault is not None:
            raise fault
        # the rows as the scan read them: latin-1 text split on any whitespace (NBSP too), each token Python's float()
        rows = [tok for tok in (line.decode("latin-1").split() for line in raw) if tok]
        motion = np.array([[float(v) for v in tok] for tok in rows], dtype=np.float64).reshape(len(rows), n_channels)
    return motion


BLOCK_FRAMES = 1024
"""Motion rows :meth:`BvhReader.blocks` yields at a time (its memory: a block, whatever the take's length)."""


class BvhReader:
    """A BVH file read in two steps: the header when made, then the MOTION rows in blocks of frames.

    ``skeleton``, ``frame_time`` (s), ``n_frames`` (the ``Frames:`` count) and ``name`` are known from the header;
    :meth:`blocks` reads the motion, a fresh pass from the first row on each call, checking every row as
    :func:`read_bvh` does (:class:`~axisbridge.errors.BvhFormatError` with ``path:line``) and, at the end, the
    count of rows against ``Frames:``.
    """

    def __init__(self, open_stream: Callable[[], IO[bytes]], path: str | None, name: str) -> None:
        self._open = open_stream
        self.path = path
        with open_stream() as fh:
            lines = Lines(fh, path, BvhFormatError, "BVH")
            self._header = _parse_header(lines)
            self._skip = lines.number
            self.n_channels = sum(len(c) for c in self._header.channels)
            self._motion_at = fh.tell()
            self._remaining = fh.seek(0, io.SEEK_END) - self._motion_at
        _check_frame_count(self._header, self.n_channels, self._remaining, path)
        self.skeleton = _skeleton(self._header, path, name)
        self.name = name
        self.frame_time = self._header.frame_time
        self.n_frames = self._header.frames

    @classmethod
    def open(cls, path: str | os.PathLike[str], name: str | None = None) -> BvhReader:
        """The reader of the file at ``path`` (``name`` defaults to its stem)."""
        p = Path(path)
        return cls(lambda: open(p, "rb"), str(p), p.stem if name is None else name)

    def most_frames(self) -> int:
        """The most frames the rest of the file can hold (each row needs a value and a separator per channel)."""
        if self.n_channels == 0:
            return self.n_frames
        return self._remaining // (2 * self.n_channels) + 1

    def _rows(self) -> Iterator[np.ndarray]:
        """The motion as parsed, one array per chunk of text (no empty ones); then the count is checked against ``Frames:``."""
        h, path, n_channels = self._header, self.path, self.n_channels
        with self._open() as fh:
            fh.seek(self._motion_at)
            if n_channels == 0:
                if fh.read().strip():
                    raise BvhFormatError("motion values after MOTION but the hierarchy has no channels", path, self._skip + 1)
                if h.frames:
                    yield np.zeros((h.frames, 0))
                return
            count, number = 0, self._skip
            for chunk, first in _motion_chunks(fh, self._skip + 1, path):
                rows = _parse_rows(chunk, first, count, h, n_channels, path)
                number = first - 1 + chunk.count(b"\n") + (not chunk.endswith(b"\n"))
                count += rows.shape[0]
                if rows.shape[0]:
                    yield rows
            if count != h.frames:
                raise _short_motion(h, count, path, number)

    def blocks(self, frames: int = BLOCK_FRAMES) -> Iterator[np.ndarray]:
        """The motion, (rows, channels) float64 arrays of ``frames`` rows each (the last may have fewer), in file order."""
        if frames < 1:
            raise ValueError(f"frames: at least 1, got {frames}")
        pending: list[np.ndarray] = []
        have = 0
        for rows in self._rows():
            pending.append(rows)
            have += rows.shape[0]
            if have < frames:
                continue
            joined = np.concatenate(pending) if len(pending) > 1 else pending[0]
            start = 0
            while have - start >= frames:
                yield joined[start : start + frames]
                start += frames
            pending = [joined[start:]] if start < have else []
            have -= start
        if have:
            yield np.concatenate(pending) if len(pending) > 1 else pending[0]

    def read(self) -> Take:
        """The whole take (motion filled chunk by chunk into one array when the file can hold its ``Frames:``)."""
        n, c = self.n_frames, self.n_channels
        if n <= self.most_frames():
            motion = np.empty((n, c))
            done = 0
            for rows in self._rows():
                motion[done : done + rows.shape[0]] = rows  # _rows() refuses rows beyond Frames:
                done += rows.shape[0]
        else:  # cannot hold them: _rows() names where the motion ends
            motion = np.concatenate([np.zeros((0, c)), *self._rows()])
        return Take(self.skeleton, motion, self.frame_time, self.name)


def read_bvh(source: str | os.PathLike[str] | IO[str] | IO[bytes], name: str | None = None) -> Take:
    """Read a BVH file (a path, or an open text or binary stream) as a :class:`Take`.

    ``name`` defaults to the file stem; it names both the take and its
    skeleton. Raises :class:`BvhFormatError` (``path:line: what``) on
    malformed input and :class:`OSError` if the file cannot be opened.
    """
    if isinstance(source, (str, os.PathLike)):
        return BvhReader.open(source, name).read()
    label = getattr(source, "name", None)
    label = label if isinstance(label, str) else None
    if name is None:
        name = Path(label).stem if label else ""
    data = source.read()
    if isinstance(data, str):
        return parse_bvh(data, path=label, name=name)
    return BvhReader(lambda: io.BytesIO(data), label, name).read()


def parse_bvh(text: str, path: str | os.PathLike[str] | None = None, name: str | None = None) -> Take:
    """Parse BVH ``text``; ``path`` only labels error messages (and gives the default name)."""
    label = None if path is None else str(path)
    if name is None:
        name = Path(label).stem if label else ""
    data = text.encode("utf-8", errors="surrogateescape")
    return BvhReader(lambda: io.BytesIO(data), label, name).read()


# ----------------------------------------------------------------- writing
def _depth_first(skeleton: Skeleton) -> list[int]:
    order: list[int] = []
    stack = [i for i in reversed(range(skeleton.n_joints)) if skeleton.parents[i] < 0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(skeleton.children[j]))
    return order


def _hierarchy_lines(skeleton: Skeleton, order: list[int]) -> Iterator[str]:
    offsets = [skeleton.offsets] + [np.asarray(v).reshape(1, 3) for v in skeleton.end_sites.values()]
    p = decimals_for(np.concatenate(offsets))

    def nums(v: np.ndarray) -> str:
        return next(format_numbers(np.asarray(v).reshape(1, 3), p))

    yield "HIERARCHY"
    depth: list[int] = []  # open joints, innermost last
    for j in order:
        while depth and depth[-1] != skeleton.parents[j]:
            yield from _close(skeleton, depth, nums)
        pad = "\t" * len(depth)
        yield f"{pad}{'ROOT' if skeleton.parents[j] < 0 else 'JOINT'} {skeleton.joints[j]}"
        yield pad + "{"
        yield f"{pad}\tOFFSET {nums(skeleton.offsets[j])}"
        chans = skeleton.channels[j]
        yield f"{pad}\tCHANNELS {len(chans)}" + "".join(" " + c for c in chans)
        depth.append(j)
    while depth:
        yield from _close(skeleton, depth, nums)


def _close(skeleton: Skeleton, depth: list[int], nums: Callable[[np.ndarray], str]) -> Iterator[str]:
    j = depth.pop()
    pad = "\t" * len(depth)
    end = skeleton.end_sites.get(skeleton.joints[j])
    if end is not None:
        yield f"{pad}\tEnd Site"
        yield f"{pad}\t{{"
        yield f"{pad}\t\tOFFSET {nums(end)}"
        yield f"{pad}\t}}"
    yield pad + "}"


def depth_first_columns(skeleton: Skeleton) -> np.ndarray | None:
    """The motion columns in the order the file writes them (joints depth-first), or None when that is the skeleton's own."""
    order = _depth_first(skeleton)
    if order == list(range(skeleton.n_joints)):
        return None
    starts = skeleton.channel_starts
    return np.concatenate([np.arange(starts[j], starts[j + 1]) for j in order]).astype(np.intp)


def bvh_header_lines(skeleton: Skeleton, n_frames: int, frame_time: float) -> list[str]:
    """The lines from HIERARCHY to ``Frame Time:`` of a file of ``n_frames`` frames."""
    header = list(_hierarchy_lines(skeleton, _depth_first(skeleton)))
    return header + ["MOTION", f"Frames: {n_frames}", f"Frame Time: {frame_time!r}"]


def _bvh_parts(take: Take) -> tuple[list[str], np.ndarray]:
    """Header lines (HIERARCHY to Frame Time) and the motion in depth-first column order."""
    cols = depth_first_columns(take.skeleton)
    motion = take.motion if cols is None else take.motion[:, cols]
    return bvh_header_lines(take.skeleton, take.n_frames, take.frame_time), motion


def _motion_lines(motion: np.ndarray, precision: int | None) -> Iterator[str]:
    if motion.shape[1] == 0:
        return iter([""] * motion.shape[0])
    return format_numbers(motion, precision)


def format_bvh(take: Take, precision: int | None = None) -> str:
    """The BVH text of ``take`` (LF line ends, tab indents); see the module notes on precision."""
    header, motion = _bvh_parts(take)
    return "\n".join([*header, *_motion_lines(motion, precision)]) + "\n"


def write_bvh(
    take: Take,
    path: str | os.PathLike[str],
    precision: int | None = None,
    progress: Callable[[int], None] | None = None,
    overwrite: bool = True,
) -> None:
    """Write ``take`` to ``path`` as BVH (LF line ends, tab indents).

    ``precision``: decimals for the motion values; None = per column, the
    fewest that reproduce every value exactly (shortest ``repr`` if none does).
    ``progress`` is called with the number of motion rows written so far.
    ``overwrite`` False refuses a ``path`` that exists (:class:`~axisbridge.errors.OutputExistsError`).
    """
    header, motion = _bvh_parts(take)
    with create(path, "w", overwrite, encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(header) + "\n")
        write_rows(fh, _motion_lines(motion, precision), progress)

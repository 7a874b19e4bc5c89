"""An asyncio stand-in for Axis Neuron's network broadcast (SPEC section 6).

:class:`AxisNeuronSimulator` plays a :class:`~axisbridge.take.Take` the way
Axis Neuron broadcasts a live avatar:

* TCP (Axis Neuron's default): it is the *server*, listening on the BVH port
  (7001) and the calc port (7003) and streaming every frame to every
  connected client; clients may come and go. A client that does not read
  (its send buffer over ``max_client_buffer``) loses frames, counted, instead
  of slowing the others.
* UDP: it *sends* BVH datagrams to ``udp`` and calc datagrams to
  ``calc_udp`` (one packet, or one string frame, per datagram).
* Binary or string format; BVH with or without displacement (6 channels per
  joint, each non-root joint's position = its offset, as Axis Neuron writes)
  and with or without the 6 reference values (a virtual parent of Hips at the
  origin with no rotation: six zeros).
* Calc frames come from ``take.to_calc()`` (the lead's kinematics) unless a
  :class:`~axisbridge.take.CalcData` is given; calc strings over UDP are lines
  of values without prefix, so only avatar 0 is sent that way.
* ``avatars=N`` sends N copies (AvatarIndex 0..N-1, names ``<name>``,
  ``<name>_1``, ...), copy k shifted ``k * spacing_cm`` east (BVH root
  Zposition; calc X east).
* Pacing by absolute deadlines ``t0 + i * frame_time / speed``; looping by
  default, FrameIndex keeps counting across loops. If the loop falls more than
  ``max_lag`` seconds behind, the clock restarts (counted in ``late_resets``)
  instead of bursting.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from axisbridge.errors import ConfigError
from axisbridge.kinematics.rotations import euler_to_quat, quat_to_euler
from axisbridge.model.calc import CalcData
from axisbridge.model.skeleton import Skeleton
from axisbridge.protocols.axis_neuron import (
    DEFAULT_PORTS,
    REFERENCE_VALUES,
    calc_to_values,
    encode_bvh_binary,
    encode_calc_binary,
    encode_calc_line,
    encode_string,
)
from axisbridge.take import Take

__all__ = ["AxisNeuronSimulator", "avatar_names", "stream_layout", "stream_motion"]

log = logging.getLogger(__name__)

_POS = ("Xposition", "Yposition", "Zposition")


def stream_layout(skeleton: Skeleton, with_disp: bool, rotation_order: str | None = None) -> Skeleton:
    """``skeleton`` with Axis Neuron's stream channel layout.

    With displacement every joint has X/Y/Z position then its 3 rotations;
    without, only the roots keep positions. Rotations use ``rotation_order``
    (default the skeleton's).
    """
    order = (rotation_order or skeleton.rotation_order).upper()
    rot = tuple(f"{a}rotation" for a in order)
    return skeleton.with_channels([_POS + rot if (p < 0 or with_disp) else rot for p in skeleton.parents])


def stream_motion(take: Take, with_disp: bool) -> tuple[Skeleton, np.ndarray]:
    """The take's motion in the stream layout of :func:`stream_layout` (cm, degrees).

    Positions a joint does not animate are its OFFSET; a joint whose rotation
    order differs from the skeleton's is converted (same rotation, other
    angles). Returns (stream skeleton, motion (frames, channels) float64).
    """
    skel = take.skeleton
    motion = take.motion
    frames, n = motion.shape[0], skel.n_joints
    order = skel.rotation_order
    pos = np.broadcast_to(skel.offsets, (frames, n, 3)).copy()
    pcols = skel.position_columns
    has_p = pcols >= 0
    if has_p.any():
        j, a = np.nonzero(has_p)
        pos[:, j, a] = motion[:, pcols[j, a]]
    rcols = skel.rotation_columns
    rot = np.where(rcols >= 0, motion[:, np.maximum(rcols, 0)], 0.0)  # (F, J, 3) in each joint's own order
    other = [i for i, o in enumerate(skel.joint_rotation_orders) if o and o != order]
    if other:
        for i in other:
            rot[:, i] = quat_to_euler(euler_to_quat(rot[:, i], skel.joint_rotation_orders[i]), order)
    full = np.concatenate([pos, rot], axis=2)  # (F, J, 6)
    if with_disp:
        values = full.reshape(frames, 6 * n)
    else:
        cols = [
            c for i, p in enumerate(skel.parents) for c in ((6 * i + k for k in range(6)) if p < 0 else (6 * i + 3 + k for k in range(3)))
        ]
        values = full.reshape(frames, 6 * n)[:, cols]
    return stream_layout(skel, with_disp, order), values


@dataclass(eq=False)
class _Client:
    writer: asyncio.StreamWriter
    peer: str
    dropped: int = 0


@dataclass(eq=False)
class _Channel:
    """One stream (BVH or calc): its encoded frames per avatar and its receivers."""

    kind: str
    values: list[np.ndarray]  # per avatar (frames, values) float32
    clients: set[_Client] = field(default_factory=set)
    server: asyncio.AbstractServer | None = None
    udp: asyncio.DatagramTransport | None = None


class AxisNeuronSimulator:
    """Broadcast a take as Axis Neuron does (see the module docstring).

    Args:
        take: the motion to play (its ``frame_time`` sets the rate).
        host: address the TCP servers bind to.
        bvh_port: TCP BVH port (0 picks a free one; None: no BVH server).
        calc_port: TCP calc port (0 picks a free one; None: no calc server).
        fmt: ``"binary"`` or ``"string"``.
        udp: (host, port) to send BVH datagrams to; switches to UDP mode.
        calc_udp: (host, port) to send calc datagrams to (UDP mode).
        avatars: copies of the take to send.
        with_disp: send 6 values per joint (displacement on).
        with_reference: prepend the 6 reference values.
        loop: start over at the end; else stop after the last frame.
        speed: playback speed factor.
        calc: calc frames to send (default ``take.to_calc()``, computed on start).
        name: avatar 0's name (default the take's name, else ``Avatar00``).
        spacing_cm: east shift between avatar copies.
        max_client_buffer: bytes queued for a TCP client before its frames are dropped.
        max_lag: seconds behind schedule before the clock restarts.
    """

    def __init__(
        self,
        take: Take,
        *,
        host: str = "127.0.0.1",
        bvh_port: int | None = DEFAULT_PORTS[("tcp", "bvh")],
        calc_port: int | None = DEFAULT_PORTS[("tcp", "calc")],
        fmt: str = "binary",
        udp: tuple[str, int] | None = None,
        calc_udp: tuple[str, int] | None = None,
        avatars: int = 1,
        with_disp: bool = False,
        with_reference: bool = False,
        loop: bool = True,
        speed: float = 1.0,
        calc: CalcData | None = None,
        name: str | None = None,
        spacing_cm: float = 100.0,
        max_client_buffer: int = 1 << 20,
        max_lag: float = 0.25,
    ) -> None:
        if fmt not in ("binary", "string"):
            raise ConfigError(f"must be binary or string, got {fmt!r}", key="format")
        if avatars < 1:
            raise ConfigError(f"must be at least 1, got {avatars}", key="avatars")
        if not speed > 0:
            raise ConfigError(f"must be positive, got {speed}", key="speed")
        if take.n_frames < 1:
            raise ConfigError("the take has no frames", key="file")
        self.take = take
        self.host = host
        self.fmt = fmt
        self.udp_mode = udp is not None or calc_udp is not None
        self.udp_targets = {"bvh": udp, "calc": calc_udp}
        self.ports: dict[str, int | None] = {"bvh": None, "calc": None} if self.udp_mode else {"bvh": bvh_port, "calc": calc_port}
        self.n_avatars = int(avatars)
        self.with_disp = with_disp
        self.with_reference = with_reference
        self.loop = loop
        self.speed = float(speed)
        self.spacing_cm = float(spacing_cm)
        self.max_client_buffer = int(max_client_buffer)
        self.max_lag = float(max_lag)
        base = name or take.name or "Avatar00"
        self.names = list(avatar_names(base, self.n_avatars))
        self._calc = calc
        self.stream_skeleton, self.bvh_motion = stream_motion(take, with_disp)
        self._channels: dict[str, _Channel] = {}
        self.frames_sent = 0
        self.late_resets = 0
        self.dropped = 0
        self._clients_changed: asyncio.Event | None = None
        self._handlers: set[asyncio.Task[None]] = set()
        self._started = False

    # ------------------------------------------------------------- streams
    @property
    def frame_time(self) -> float:
        return self.take.frame_time

    def wanted(self, kind: str) -> bool:
        """True if the ``kind`` stream (``bvh`` / ``calc``) is served or sent."""
        return (self.udp_targets[kind] if self.udp_mode else self.ports[kind]) is not None

    def bvh_values(self, avatar: int = 0) -> np.ndarray:
        """(frames, values) float64 BVH values avatar ``avatar`` sends (reference included)."""
        values = self.bvh_motion.copy()
        if avatar:
            root_z = [self.stream_skeleton.position_columns[i, 2] for i, p in enumerate(self.stream_skeleton.parents) if p < 0]
            values[:, root_z] += avatar * self.spacing_cm
        if self.with_reference:
            values = np.concatenate([np.zeros((values.shape[0], REFERENCE_VALUES)), values], axis=1)
        return values

    @property
    def calc(self) -> CalcData:
        """The calc frames of avatar 0 (computed from the take on first use)."""
        if self._calc is None:
            self._calc = self.take.to_calc()
        return self._calc

    def calc_values(self, avatar: int = 0) -> np.ndarray:
        """(frames, values) float64 calc wire values of avatar ``avatar`` (contact after bone 21)."""
        values = calc_to_values(self.calc)
        if avatar:
            per_bone = np.arange(self.calc.n_bones) * 16 + np.where(np.arange(self.calc.n_bones) >= 21, 2, 0)
            values = values.copy()
            values[:, per_bone + 1] += avatar * self.spacing_cm / 100.0  # X east, metres
        return values

    def _frame_payloads(self, channel: _Channel, i: int) -> list[bytes]:
        """The wire bytes of frame ``i`` for every avatar (one item per packet / string frame)."""
        row = i % self.take.n_frames
        out: list[bytes] = []
        for k, (name, values) in enumerate(zip(self.names, channel.values)):
            v = values[row]
            if self.fmt == "binary":
                if channel.kind == "bvh":
                    out.append(encode_bvh_binary(v, k, name, i, self.with_disp, self.with_reference))
                else:
                    out.append(encode_calc_binary(v, k, name, i))
            elif channel.kind == "calc" and self.udp_mode:
                if k == 0:
                    out.append(encode_calc_line(v))
            else:
                out.append(encode_string(v, k, name))
        return out

    # ------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Compute the frames and open the servers / UDP sockets."""
        if self._started:
            return
        self._clients_changed = asyncio.Event()
        loop = asyncio.get_running_loop()
        for kind in ("bvh", "calc"):
            if not self.wanted(kind):
                continue
            if kind == "bvh":
                values = [self.bvh_values(k).astype("<f4") for k in range(self.n_avatars)]
            else:
                values = [self.calc_values(k).astype("<f4") for k in range(self.n_avatars)]
            channel = _Channel(kind, values)
            try:
                if self.udp_mode:
                    target = self.udp_targets[kind]
                    assert target is not None
                    channel.udp, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol, remote_addr=target)
                else:
                    port = self.ports[kind]
                    assert port is not None
                    channel.server = await asyncio.start_server(functools.partial(self._serve, channel), self.host, port)
                    self.ports[kind] = channel.server.sockets[0].getsockname()[1]
            except OSError as err:
                await self._close_channels()
                where = f"UDP {self.udp_targets[kind]}" if self.udp_mode else f"TCP {self.host}:{self.ports[kind]}"
                raise ConfigError(f"cannot open the {kind} stream on {where}: {err.strerror or err}", key=f"{kind}-port") from None
            self._channels[kind] = channel
        self._started = True
        log.info("simulator: %s", self.describe())

    def describe(self) -> str:
        """One line: what is served where."""
        parts = []
        for kind in self._channels:
            if self.udp_mode:
                host, port = self.udp_targets[kind] or ("?", 0)
                parts.append(f"{kind} to udp://{host}:{port}")
            else:
                parts.append(f"{kind} on tcp://{self.host}:{self.ports[kind]}")
        rate = 1.0 / self.frame_time
        return (
            f"{self.names[0]}: {self.take.skeleton.n_joints} joints, {self.take.n_frames} frames at {rate:.4g} Hz x{self.speed:g}, "
            f"{self.n_avatars} avatar(s), {self.fmt}, " + ", ".join(parts)
        )

    async def _serve(self, channel: _Channel, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        client = _Client(writer, f"{peer[0]}:{peer[1]}" if peer else "?")
        channel.clients.add(client)
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
            task.add_done_callback(self._handlers.discard)
        log.info("simulator: %s client %s connected", channel.kind, client.peer)
        if self._clients_changed is not None:
            self._clients_changed.set()
        try:
            while await reader.read(4096):  # Axis Neuron's command channel: read and ignore
                pass
        except OSError as err:
            log.debug("simulator: %s client %s: %s", channel.kind, client.peer, err)
        finally:
            channel.clients.discard(client)
            writer.close()
            log.info("simulator: %s client %s left", channel.kind, client.peer)
            if self._clients_changed is not None:
                self._clients_changed.set()

    def clients(self, kind: str = "bvh") -> int:
        """Connected TCP clients of the ``kind`` stream."""
        ch = self._channels.get(kind)
        return len(ch.clients) if ch else 0

    async def wait_clients(self, n: int = 1, kind: str = "bvh", timeout: float = 10.0) -> None:
        """Wait until ``n`` TCP clients of ``kind`` are connected (TimeoutError after ``timeout``)."""
        assert self._clients_changed is not None, "start() first"

        async def _wait() -> None:
            while self.clients(kind) < n:
                self._clients_changed.clear()  # type: ignore[union-attr]
                await self._clients_changed.wait()  # type: ignore[union-attr]

        await asyncio.wait_for(_wait(), timeout)

    def send_frame(self, i: int) -> None:
        """Send frame ``i`` (FrameIndex ``i``, take row ``i % frames``) on every stream, now."""
        for channel in self._channels.values():
            payloads = self._frame_payloads(channel, i)
            if channel.udp is not None:
                for p in payloads:
                    channel.udp.sendto(p)
                continue
            data = b"".join(payloads)
            for client in list(channel.clients):
                transport = client.writer.transport
                if transport.is_closing():
                    channel.clients.discard(client)
                    continue
                if transport.get_write_buffer_size() > self.max_client_buffer:
                    client.dropped += 1
                    self.dropped += 1
                    if client.dropped == 1:
                        log.warning("simulator: %s client %s is not reading; dropping its frames", channel.kind, client.peer)
                    continue
                client.writer.write(data)
        self.frames_sent += 1

    async def stream(self, duration: float | None = None) -> None:
        """Send frames paced by absolute deadlines until ``duration`` s, or the end when not looping."""
        await self.start()
        clock = asyncio.get_running_loop()
        dt = self.frame_time / self.speed
        t0 = clock.time()
        end = None if duration is None else t0 + duration
        i = 0
        while self.loop or i < self.take.n_frames:
            deadline = t0 + i * dt
            if end is not None and deadline >= end:
                break
            lag = clock.time() - deadline
            if lag < 0:
                await asyncio.sleep(-lag)
            elif lag > self.max_lag:
                self.late_resets += 1
                log.warning("simulator: %.0f ms behind schedule; restarting the clock", lag * 1e3)
                t0 = clock.time() - i * dt
            self.send_frame(i)
            i += 1

    async def run(self, duration: float | None = None) -> None:
        """:meth:`start`, :meth:`stream`, then :meth:`stop`, even when cancelled."""
        try:
            await self.stream(duration)
        finally:
            await self.stop()

    async def _close_channels(self) -> None:
        for channel in self._channels.values():
            if channel.server is not None:
                channel.server.close()
            for client in list(channel.clients):
                client.writer.transport.abort()
            channel.clients.clear()
            if channel.udp is not None:
                channel.udp.close()
        for channel in self._channels.values():
            if channel.server is not None:
                with contextlib.suppress(OSError):
                    await channel.server.wait_closed()
        if self._handlers:  # let the client handlers see their connection end
            _done, pending = await asyncio.wait(list(self._handlers), timeout=2.0)
            for task in pending:
                task.cancel()
        self._channels.clear()

    async def stop(self) -> None:
        """Close the servers and drop every client (they see the connection end)."""
        await self._close_channels()
        self._started = False

    async def __aenter__(self) -> AxisNeuronSimulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()


def avatar_names(base: str, n: int) -> Sequence[str]:
    """The avatar names the simulator uses for ``n`` copies named after ``base``."""
    return [base] + [f"{base}_{k}" for k in range(1, n)]

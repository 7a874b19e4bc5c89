"""The OSC sink ``osc``: VMC (default) or the native axisbridge profile over UDP.

URI ``osc://HOST:PORT?profile=vmc|native&max_datagram=1472``; in TOML
``[[sinks]] type = "osc"`` with ``host``/``port`` and/or ``targets =
["HOST:PORT", ...]`` to send the same datagrams to several receivers.

* ``profile = "vmc"`` (SPEC section 8, :mod:`axisbridge.protocols.vmc`): per
  frame Root/Pos, one Bone/Pos per humanoid bone (local, Unity axes, metres),
  OK and T. VMC animates one avatar, so one actor is sent: ``actor`` if set,
  else the first actor seen (frames of other actors are counted as
  ``other_actor_frames``).
* ``profile = "native"`` (CONTRACT.md "OSC"): per joint
  ``/axisbridge/<actor>/<joint> (f)px py pz qw qx qy qz``: global pose, metres,
  BVH axes (X north, Y up, Z east), quaternion scalar first; every actor.

A frame becomes as few bundles (time tag "immediately") as fit in
``max_datagram`` bytes. The socket is a non-blocking UDP socket: a datagram
the kernel cannot take now (``EAGAIN``) or refuses (``ECONNREFUSED`` and other
``OSError``) is counted and logged, never fatal.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from axisbridge.errors import AxisBridgeError, ConfigError
from axisbridge.kinematics.fk import forward_kinematics
from axisbridge.model.frame import Frame
from axisbridge.model.messages import Publication
from axisbridge.model.skeleton import Skeleton
from axisbridge.plugin.base import Sink
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri
from axisbridge.protocols.osc import DEFAULT_MAX_DATAGRAM, RowEncoder, address_part, pack_elements
from axisbridge.protocols.vmc import VMC_PORT, VmcEncoder, VmcMapping

__all__ = ["OscSink", "NativeEncoder", "parse_target"]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
_MIN_DATAGRAM = 128


def parse_target(text: str, key: str = "targets") -> tuple[str, int]:
    """``"HOST:PORT"`` (``"[v6]:PORT"`` for IPv6) -> (host, port); ConfigError naming ``key``."""
    try:
        return host_port("//" + text.strip(), text, default_port=VMC_PORT)
    except ConfigError as err:
        raise ConfigError(f"{text!r} is not HOST:PORT ({err})", key=key) from None


class NativeEncoder:
    """``/axisbridge/<actor>/<joint> (f)px py pz qw qx qy qz`` for every joint of one skeleton.

    Global poses come from :func:`axisbridge.kinematics.fk.forward_kinematics`
    on the frame's BVH values: positions cm -> m, BVH axes kept.
    """

    def __init__(self, actor: str, skeleton: Skeleton) -> None:
        self.skeleton = skeleton
        prefix = "/axisbridge/" + address_part(actor) + "/"
        self._rows = RowEncoder.addressed([prefix + address_part(j) for j in skeleton.joints], 7)

    def poses(self, values: np.ndarray) -> np.ndarray:
        """(joints, 7) rows px py pz (m) qw qx qy qz of one frame of BVH ``values``."""
        pos, quat = forward_kinematics(self.skeleton, np.asarray(values, dtype=np.float64)[None])
        out = np.empty((self.skeleton.n_joints, 7))
        out[:, :3] = pos[0] * 0.01
        out[:, 3:] = quat[0]
        return out

    def encode(self, values: np.ndarray) -> list[bytes]:
        return self._rows.encode(self.poses(values))


@dataclass
class _ActorState:
    skeleton: Skeleton
    encoder: VmcEncoder | NativeEncoder


class OscSink(Sink):
    """Sends each frame as OSC bundles over UDP to one or more receivers."""

    OPTIONS: ClassVar[dict[str, Option]] = {
        "host": Option(str, None, "receiver host (default 127.0.0.1 when no targets are given)"),
        "port": Option(int, None, f"receiver UDP port (default {VMC_PORT})", minimum=1),
        "targets": Option(list, [], "more receivers, each HOST:PORT"),
        "profile": Option(
            str, "vmc", "vmc (humanoid bones for VSeeFace, EVMC4U, ...) or native (global joint poses)", choices=("vmc", "native")
        ),
        "max_datagram": Option(int, DEFAULT_MAX_DATAGRAM, "largest UDP datagram in bytes; bundles are split to fit", minimum=_MIN_DATAGRAM),
        "actor": Option(str, "", "VMC only: the actor to send (default: the first actor seen)"),
        "upper_chest": Option(bool, True, "VMC only: send UpperChest (else the top spine joint is folded into Chest)"),
        "name": Option(str, "", "sink name in status messages (default osc://HOST:PORT of its targets)"),
    }

    #: UDP sends on a non-blocking socket never wait (a full buffer is counted as would_block): the hub
    #: calls publish_now() from its pipeline step, so a live avatar always gets the newest pose, no backlog
    inline = True

    def __init__(
        self,
        host: str | None = None,
        port: int | None = None,
        targets: list[str] | None = None,
        profile: str = "vmc",
        max_datagram: int = DEFAULT_MAX_DATAGRAM,
        actor: str = "",
        upper_chest: bool = True,
        name: str = "",
    ) -> None:
        if port is not None and not 0 < port < 65536:
            raise ConfigError(f"must be a UDP port from 1 to 65535, got {port}", key="port")
        dests = []
        if host is not None or port is not None:
            dests.append((host or DEFAULT_HOST, VMC_PORT if port is None else port))
        dests += [parse_target(t) for t in targets or []]
        if not dests:
            dests.append((DEFAULT_HOST, VMC_PORT))
        for h, p in dests:
            if not 0 < p < 65536:
                raise ConfigError(f"{h}:{p}: must be a UDP port from 1 to 65535", key="targets")
        self.destinations: list[tuple[str, int]] = dests
        self.profile = profile
        self.max_datagram = int(max_datagram)
        self.actor = actor
        self.upper_chest = bool(upper_chest)
        self.name = name or "osc://" + ",".join(f"{h}:{p}" for h, p in dests)  # where it sends, in status and the start-up line
        self._addrs: list[tuple[socket.socket, tuple[Any, ...]]] = []
        self._sockets: list[socket.socket] = []
        self._actors: dict[str, _ActorState] = {}
        self._t0 = time.monotonic()
        self._errors_logged: set[tuple[str, int]] = set()
        self.counters: dict[str, int] = {
            "frames": 0,
            "datagrams": 0,
            "bytes": 0,
            "send_errors": 0,
            "would_block": 0,
            "skipped_frames": 0,
            "other_actor_frames": 0,
        }

    # ---------------------------------------------------------------- options
    @classmethod
    def options_from_uri(cls, uri: str) -> dict[str, Any]:
        _scheme, rest, query = split_uri(uri)
        out: dict[str, Any] = dict(query)
        if rest.strip("/"):
            host, port = host_port(rest, uri, default_port=VMC_PORT)
            out["host"], out["port"] = host, port
        return out

    # -------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        """Resolve every target and open one non-blocking UDP socket per address family."""
        loop = asyncio.get_running_loop()
        by_family: dict[int, socket.socket] = {}
        for host, port in self.destinations:
            try:
                infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM, proto=socket.IPPROTO_UDP)
            except OSError as err:
                raise ConfigError(
                    f"cannot resolve OSC target {host}:{port}: {err}", key="targets" if len(self.destinations) > 1 else "host"
                ) from None
            family, _type, _proto, _canon, sockaddr = infos[0]
            sock = by_family.get(family)
            if sock is None:
                sock = socket.socket(family, socket.SOCK_DGRAM)
                sock.setblocking(False)
                by_family[family] = sock
            self._addrs.append((sock, sockaddr))
        self._sockets = list(by_family.values())
        self._t0 = time.monotonic()
        log.info("osc sink (%s) sending to %s", self.profile, ", ".join(f"{h}:{p}" for h, p in self.destinations))

    async def stop(self) -> None:
        for sock in self._sockets:
            sock.close()
        self._sockets = []
        self._addrs = []

    # ---------------------------------------------------------------- publish
    async def publish(self, publication: Publication) -> None:
        self.publish_now(publication)

    def publish_now(self, publication: Publication) -> None:
        frame = publication.frame
        if frame is None:
            return
        datagrams = self.encode_frame(frame)
        if datagrams:
            self.send(datagrams)

    def encode_frame(self, frame: Frame) -> list[bytes]:
        """The datagrams of one frame ([] when the frame is skipped and counted)."""
        if self.profile == "vmc":
            if not self.actor:
                self.actor = frame.actor
            if frame.actor != self.actor:
                self.counters["other_actor_frames"] += 1
                return []
        values = frame.values
        if values is None or not np.all(np.isfinite(values)):
            self._skip(frame, "no BVH values" if values is None else "non-finite BVH values")
            return []
        state = self._actors.get(frame.actor)
        try:
            if state is None or state.skeleton is not frame.skeleton:
                state = _ActorState(frame.skeleton, self._make_encoder(frame))
                self._actors[frame.actor] = state
            if isinstance(state.encoder, VmcEncoder):
                elements = state.encoder.encode(values, time.monotonic() - self._t0)
            else:
                elements = state.encoder.encode(values)
            datagrams = pack_elements(elements, self.max_datagram)
        except AxisBridgeError as err:
            self._skip(frame, str(err))
            return []
        self.counters["frames"] += 1
        return datagrams

    def _make_encoder(self, frame: Frame) -> VmcEncoder | NativeEncoder:
        if self.profile == "vmc":
            return VmcEncoder(VmcMapping.from_skeleton(frame.skeleton, self.upper_chest))
        return NativeEncoder(frame.actor, frame.skeleton)

    def _skip(self, frame: Frame, reason: str) -> None:
        self.counters["skipped_frames"] += 1
        level = logging.WARNING if self.counters["skipped_frames"] == 1 else logging.DEBUG
        log.log(
            level, "osc sink: skipped frame %d of %r (%d so far): %s", frame.frame, frame.actor, self.counters["skipped_frames"], reason
        )

    def send(self, datagrams: list[bytes]) -> None:
        """Send ``datagrams`` to every target; failures are counted and logged, not raised."""
        for sock, addr in self._addrs:
            for dgram in datagrams:
                try:
                    sock.sendto(dgram, addr)
                except BlockingIOError:
                    self.counters["would_block"] += 1
                except OSError as err:
                    self.counters["send_errors"] += 1
                    key = (str(addr), err.errno or 0)
                    level = logging.DEBUG if key in self._errors_logged else logging.WARNING
                    self._errors_logged.add(key)
                    log.log(level, "osc sink: send to %s failed (%d errors so far): %s", addr[:2], self.counters["send_errors"], err)
                else:
                    self.counters["datagrams"] += 1
                    self.counters["bytes"] += len(dgram)

    def stats(self) -> dict[str, Any]:
        extra = {"actor": self.actor} if self.profile == "vmc" else {}
        return {"profile": self.profile, "targets": [f"{h}:{p}" for h, p in self.destinations], **extra, **self.counters}

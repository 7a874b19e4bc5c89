"""What the hub hands to sinks.

For every source frame the hub builds one :class:`Publication`: the frame
itself plus its encoded messages (``skeleton/<actor>`` when due, then
``bvh/<actor>`` and ``calc/<actor>``); a status tick is a publication with
no frame and one ``status`` message. Payloads are encoded once, in the hub,
so every sink (ZeroMQ, MCAP, ...) sends the same bytes; only ``pub_ns`` is
added per send (see :mod:`axisbridge.protocols.payload`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from axisbridge.model.frame import Frame

__all__ = ["Message", "Publication", "TOPIC_KINDS"]

TOPIC_KINDS = ("skeleton", "bvh", "calc", "status")


@dataclass(slots=True, eq=False)
class Message:
    """One topic message.

    Attributes:
        topic: ``skeleton/<actor>``, ``bvh/<actor>``, ``calc/<actor>`` or ``status``.
        body: the msgpack payload *without* its final ``pub_ns`` entry; finish
            it with :func:`axisbridge.protocols.payload.finish` just before sending.
        stamp_ns: ``time.time_ns()`` when the hub received the source frame
            (the MCAP log time).
    """

    topic: str
    body: bytes
    stamp_ns: int

    @property
    def kind(self) -> str:
        return self.topic.split("/", 1)[0]


@dataclass(slots=True, eq=False)
class Publication:
    """The messages of one source frame (``frame`` set) or of one status tick (``frame`` None).

    ``trace`` is the frame's row in the hub's stage profile (-1 when the hub
    is not profiling): each sink's delivery is marked on it.
    """

    messages: list[Message] = field(default_factory=list)
    frame: Frame | None = None
    trace: int = -1

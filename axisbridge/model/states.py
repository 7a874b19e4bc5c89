"""The states a source reports on the status topic (docs/protocol.md "status")."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["SourceState"]


class SourceState(StrEnum):
    """A source's state; its value is the name the status topic carries."""

    STARTING = "starting"
    CONNECTING = "connecting"
    WAITING = "waiting"  # bound / connected, no data yet
    STREAMING = "streaming"
    STALLED = "stalled"  # connected, but no frames for the source's idle limit
    RECONNECTING = "reconnecting"
    RESTARTING = "restarting"  # failed unexpectedly; the hub starts it again after a back-off
    FINISHED = "finished"
    FAILED = "failed"  # stopped by an error the user must fix (AxisBridgeError); not restarted

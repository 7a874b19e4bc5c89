"""The former name of :mod:`axisbridge.protocols.suit_frame`: its classes under their former names.

``HubFrame`` is :class:`~axisbridge.protocols.suit_frame.SuitFrame`,
``HubFrameDecoder`` is :class:`~axisbridge.protocols.suit_frame.SuitFrameDecoder`
and ``encode_hub_frame`` is :func:`~axisbridge.protocols.suit_frame.encode_suit_frame`.
New code imports :mod:`axisbridge.protocols.suit_frame`.
"""

from __future__ import annotations

from axisbridge.protocols.suit_frame import SuitFrame as HubFrame
from axisbridge.protocols.suit_frame import SuitFrameDecoder as HubFrameDecoder
from axisbridge.protocols.suit_frame import encode_suit_frame as encode_hub_frame

__all__ = ["HubFrame", "HubFrameDecoder", "encode_hub_frame"]

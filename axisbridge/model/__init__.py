"""The data model at the bottom of the stack: what every other layer passes around.

* :class:`~axisbridge.model.skeleton.Skeleton`: a BVH hierarchy (joints,
  parents, offsets in cm, channels, end sites).
* :class:`~axisbridge.model.calc.CalcData`: per-segment X, V, Q, A, W and
  foot contact.
* :class:`~axisbridge.model.frame.Frame`: one instant of one actor, the one
  frame type that flows through the hub.
* :class:`~axisbridge.model.messages.Publication` and
  :class:`~axisbridge.model.messages.Message`: what the hub hands to sinks.
* :class:`~axisbridge.model.states.SourceState`: what a source reports.
* :mod:`~axisbridge.model.presets`: the Axis Neuron skeleton template and
  calc bone orders (SPEC sections 3 and 4).

Nothing here imports any other axisbridge layer but the errors.
"""

from axisbridge.model.calc import DEFAULT_CALC_FRAME_TIME, CalcData
from axisbridge.model.frame import Frame
from axisbridge.model.messages import TOPIC_KINDS, Message, Publication
from axisbridge.model.skeleton import Skeleton
from axisbridge.model.states import SourceState

__all__ = ["CalcData", "DEFAULT_CALC_FRAME_TIME", "Frame", "Message", "Publication", "Skeleton", "SourceState", "TOPIC_KINDS"]

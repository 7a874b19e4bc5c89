"""Stand-ins for the hardware (installed as ``axisbridge_simulator``).

* :class:`AxisNeuronSimulator` (:mod:`.axis`): Axis Neuron's BVH / calc
  broadcast over TCP (server) or UDP (sender), SPEC section 6.
* :mod:`.sensors` / :mod:`.sensors_wire`: a take as the raw packets of 17
  IMU modules with realistic errors, sent over UDP or a serial port;
  :mod:`.pose_motion`: the motion between its calibration poses and into
  the take (local-rotation blends, a quarter turn on planted feet).
* :mod:`.gait`: a walk whose feet roll on still points (a truth for the
  hip drift that captured walks, which slide their feet, cannot be).
"""

from __future__ import annotations

from axisbridge_simulator.axis import AxisNeuronSimulator, stream_layout, stream_motion

__all__ = ["AxisNeuronSimulator", "stream_layout", "stream_motion"]

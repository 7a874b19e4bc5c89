"""axisbridge: real-time streaming middleware for Perception Neuron / Axis Neuron.

Quick start::

    import axisbridge as ab
    take = ab.load("walk.bvh")          # .bvh, .calc or .mcap -> Take
    pos, quat = take.world()            # cm, global BVH axes; s, x, y, z
    calc = take.to_calc()               # X V Q A W contact (SPEC section 1)
    ab.save(take, "walk.calc")          # by suffix: .bvh, .calc, .csv, .mcap

Units and axes follow SPEC section 1: BVH in cm and degrees with X north,
Y up, Z east; calc X and V in metres, north-east-down.
"""

from axisbridge._version import __version__
from axisbridge.errors import (
    AxisBridgeError,
    BvhFormatError,
    CalcFormatError,
    ConfigError,
    FormatError,
    PluginError,
    ProtocolError,
    SensorPacketError,
    SkeletonMismatchError,
)
from axisbridge.formats import load, save
from axisbridge.model.calc import CalcData
from axisbridge.model.presets import CALC_BONES_21, CALC_BONES_59, axis_neuron_skeleton
from axisbridge.model.skeleton import Skeleton
from axisbridge.take import Take

__all__ = [
    "__version__",
    "load",
    "save",
    "Take",
    "CalcData",
    "Skeleton",
    "axis_neuron_skeleton",
    "CALC_BONES_21",
    "CALC_BONES_59",
    "AxisBridgeError",
    "BvhFormatError",
    "CalcFormatError",
    "ConfigError",
    "FormatError",
    "PluginError",
    "ProtocolError",
    "SensorPacketError",
    "SkeletonMismatchError",
]

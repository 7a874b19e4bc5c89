"""The embedded default configuration (what ``axisbridge serve`` runs with no config and no URIs).

The bundled demo take (59-joint Axis Neuron skeleton) replayed in a loop at
its recorded rate, published on ZeroMQ ``tcp://127.0.0.1:7100`` and as VMC
over OSC to ``127.0.0.1:39539`` (CONTRACT.md, "Command line").
``configs/default.toml`` holds the same TOML, for users to copy and edit.
"""

from __future__ import annotations

from axisbridge.hub.config import HubConfig, build_config, parse_config

__all__ = ["DEFAULT_TOML", "DEFAULT_ZMQ_ENDPOINT", "DEFAULT_OSC_HOST", "DEFAULT_OSC_PORT", "default_config"]

DEFAULT_ZMQ_ENDPOINT = "tcp://127.0.0.1:7100"
DEFAULT_OSC_HOST = "127.0.0.1"
DEFAULT_OSC_PORT = 39539

DEFAULT_TOML = """\
# The embedded default of `axisbridge serve` (no -c, no --source, no --sink).
# The bundled demo take, looped at its recorded rate, to ZeroMQ and VMC/OSC.

[hub]
status_interval = 1.0     # seconds between `status` messages (at most 1)
calc_bones = "all"        # calc computed from BVH frames: "all" (59 bones with fingers) or "body" (the 21 body segments)
max_actors = 32           # distinct actors each source may bring (frames of further ones are dropped and counted)

[[sources]]
type = "replay"
path = "@demo"            # "@demo" = the bundled demo take (axisbridge.data.demo_path())
speed = 1.0               # 1 = the recorded rate
loop = true

[[sinks]]
type = "zmq+tcp"
host = "127.0.0.1"        # a PUB socket bound on tcp://127.0.0.1:7100
port = 7100

[[sinks]]
type = "osc"
host = "127.0.0.1"        # VMC receivers (VSeeFace, EVMC4U, ...) listen on 39539
port = 39539
profile = "vmc"
"""


def default_config(parts: tuple[str, ...] = ("sources", "sinks")) -> HubConfig:
    """The embedded default, validated and built.

    ``parts`` limits what is built (``"sources"``, ``"sinks"``), so that
    ``serve --source URI`` never touches the demo take and ``serve --sink
    URI`` never imports the default sinks.
    """
    data = parse_config(DEFAULT_TOML, "<embedded default>")
    data = {k: v for k, v in data.items() if k == "hub" or k in parts}
    return build_config(data, "<embedded default>")

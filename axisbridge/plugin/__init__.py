"""The plugin API: what a source or sink implements, and how the hub finds and builds them.

* :mod:`.base`: the :class:`Source` and :class:`Sink` abstract bases, the
  whole contract the hub relies on (docs/plugins.md).
* :mod:`.options`: typed options (:class:`Option`), from URIs and TOML.
* :mod:`.uri`: ``scheme:rest?query`` URIs.
* :mod:`.registry`: the entry-point groups ``axisbridge.sources`` and
  ``axisbridge.sinks``, loaded lazily by name.
* :mod:`.pacing`: absolute-deadline pacing for sources that play a file.
"""

from axisbridge.model.states import SourceState
from axisbridge.plugin.base import Plugin, Recalibrating, Sink, Source, SourceFactory
from axisbridge.plugin.options import Option
from axisbridge.plugin.uri import host_port, split_uri

__all__ = ["Option", "Plugin", "Recalibrating", "Sink", "Source", "SourceFactory", "SourceState", "host_port", "split_uri"]

"""The plugin contract on the base classes: context managers, states, the recalibration protocol."""

from __future__ import annotations

from _genplugin import CollectSink, GenSource

from axisbridge.model.states import SourceState
from axisbridge.plugin import Recalibrating
from axisbridge_plugins.sources.replay import ReplaySource
from axisbridge_plugins.sources.sensors import UdpSensorSource


async def test_a_sink_is_an_async_context_manager_that_starts_and_stops() -> None:
    sink = CollectSink()
    async with sink as entered:
        assert entered is sink and sink.started and not sink.stopped
    assert sink.stopped


async def test_a_source_is_an_async_context_manager_that_closes() -> None:
    src = GenSource(actor="a", rate=0, frames=3)
    async with src as entered:
        got = [f.frame async for f in entered.frames()]
    assert got == [0, 1, 2] and src.closed


def test_source_states_are_a_str_enum_whose_values_the_status_topic_carries() -> None:
    assert SourceState.STALLED == "stalled" and str(SourceState.RESTARTING) == "restarting"
    assert {s.value for s in SourceState} >= {"starting", "waiting", "streaming", "stalled", "restarting", "finished", "failed"}


def test_sensor_sources_declare_recalibration_and_others_do_not() -> None:
    assert isinstance(UdpSensorSource(host="127.0.0.1", port=0), Recalibrating)
    assert not isinstance(ReplaySource("@demo"), Recalibrating)

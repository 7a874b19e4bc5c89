"""The plugin registry: real entry-point discovery, lazy imports, URI schemes, TOML tables."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from _entrypoints import BUILTIN_SINKS, BUILTIN_SOURCES, SCHEME_ALIASES, TEST_SINKS, TEST_SOURCES, TESTS, make_dist

from axisbridge.errors import ConfigError, PluginError
from axisbridge.plugin import registry
from axisbridge.plugin.base import Sink, Source


@pytest.fixture
def test_plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    site = make_dist(
        tmp_path / "site",
        "axisbridge_testplugins",
        TEST_SOURCES,
        {
            **TEST_SINKS,
            "broken": "no_such_module_for_axisbridge:Thing",
            "notaplugin": "json:dumps",
            "missingattr": "json:NoSuchThing",
            "asource": "_genplugin:GenSource",
        },
    )
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.syspath_prepend(str(TESTS))
    return site


def test_builtins_are_registered_by_entry_points() -> None:
    assert BUILTIN_SOURCES | set(SCHEME_ALIASES) <= set(registry.available("source"))
    assert BUILTIN_SINKS <= set(registry.available("sink"))


def test_listing_and_loading_import_only_the_named_plugin(tmp_path: Path) -> None:
    site = make_dist(tmp_path / "site", "axisbridge_testplugins", TEST_SOURCES, TEST_SINKS)
    code = (
        f"import sys; sys.path[:0] = [{str(site)!r}, {str(TESTS)!r}]\n"
        "from axisbridge.plugin import registry\n"
        "registry.available('source'); registry.available('sink')\n"
        "assert not [m for m in sys.modules if m.startswith('axisbridge_plugins.')], 'listing imported plugins'\n"
        "cls = registry.load_plugin('source', 'gen')\n"
        "assert '_genplugin' in sys.modules\n"
        "assert not [m for m in sys.modules if m.startswith('axisbridge_plugins.')], 'loading gen imported built-ins'\n"
        "print(cls.plugin_name)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "gen"


def test_load_sets_plugin_name_and_checks_the_base_class(test_plugins: Path) -> None:
    cls = registry.load_source("gen")
    assert issubclass(cls, Source) and cls.plugin_name == "gen"
    sink = registry.load_sink("collect")
    assert issubclass(sink, Sink) and sink.plugin_name == "collect"
    with pytest.raises(PluginError, match="not a subclass of axisbridge.plugin.base.Sink"):
        registry.load_sink("notaplugin")
    with pytest.raises(PluginError, match="not a subclass of axisbridge.plugin.base.Sink"):
        registry.load_sink("asource")  # a class, but a source registered as a sink
    with pytest.raises(PluginError, match="cannot be imported"):
        registry.load_sink("broken")
    with pytest.raises(PluginError, match="does not exist"):
        registry.load_sink("missingattr")


def test_a_name_registered_twice_is_the_first_distribution_s_and_said(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    first = make_dist(tmp_path / "first", "axisbridge_first", sinks={"twice": "_genplugin:CollectSink"})
    second = make_dist(tmp_path / "second", "axisbridge_second", sinks={"twice": "json:dumps"})
    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.syspath_prepend(str(second))
    monkeypatch.syspath_prepend(str(first))  # first on sys.path
    with caplog.at_level("WARNING", logger="axisbridge.plugin.registry"):
        cls = registry.load_sink("twice")
    assert cls.__name__ == "CollectSink"
    assert "registered twice" in caplog.text and "_genplugin:CollectSink" in caplog.text and "json:dumps" in caplog.text


def test_unknown_plugin_names_the_known_ones(test_plugins: Path) -> None:
    with pytest.raises(PluginError) as info:
        registry.load_plugin("source", "nosuch")
    msg = str(info.value)
    assert "unknown source 'nosuch'" in msg
    for name in ("gen", "replay", "axis+tcp"):
        assert name in msg
    with pytest.raises(PluginError, match="unknown sink 'gen'"):
        registry.load_sink("gen")  # a source name is not a sink


@pytest.mark.parametrize(
    ("uri", "name"),
    [
        ("osc://127.0.0.1:39539?profile=vmc", "osc"),
        ("record:out.mcap", "record"),
        ("zmq+tcp://127.0.0.1:7100", "zmq+tcp"),
        ("axis+udp://0.0.0.0:7002?data=calc", "axis+udp"),
        ("usb:0x1234:0x5678", "usb"),
        ("Replay:C:/takes/walk.bvh", "replay"),
    ],
)
def test_uri_scheme_is_the_plugin_name(uri: str, name: str) -> None:
    assert registry.plugin_name_of(uri) == name


def test_uri_without_scheme_is_refused() -> None:
    with pytest.raises(ConfigError, match="is not a URI"):
        registry.plugin_name_of("walk.bvh")


def test_source_and_sink_from_uri(test_plugins: Path) -> None:
    src = registry.source_from_uri("gen:alice?rate=60&frames=5")
    assert type(src).__name__ == "GenSource"
    assert (src.actor, src.rate, src.n_frames) == ("alice", 60.0, 5)
    sink = registry.sink_from_uri("collect:?delay=0.25&queue=3")
    assert (sink.delay, sink.queue_size) == (0.25, 3)


def test_bad_uri_options_say_key_and_reason(test_plugins: Path) -> None:
    with pytest.raises(ConfigError) as info:
        registry.source_from_uri("gen:alice?rate=abc")
    assert "rate: expected a number, got 'abc'" in str(info.value)
    with pytest.raises(ConfigError, match=r"colour: unknown option for gen \(known: actor, calc"):
        registry.source_from_uri("gen:alice?colour=red")
    with pytest.raises(PluginError, match="unknown sink 'nosuch'"):
        registry.sink_from_uri("nosuch://x:1")


def test_from_table(test_plugins: Path) -> None:
    src = registry.from_table("source", {"type": "gen", "actor": "bob", "rate": 30, "name": "bob's suit"}, "sources[0]", "x.toml")
    assert src.actor == "bob" and src.rate == 30.0 and src.name == "bob's suit"
    with pytest.raises(ConfigError, match=r"^x.toml: sources\[2\].type: required key is missing"):
        registry.from_table("source", {"actor": "bob"}, "sources[2]", "x.toml")
    with pytest.raises(ConfigError, match=r"^x.toml: sinks\[1\].type: unknown sink 'nope' \(known sinks: .*collect"):
        registry.from_table("sink", {"type": "nope"}, "sinks[1]", "x.toml")
    with pytest.raises(ConfigError, match=r"^x.toml: sinks\[0\].queue: expected an integer, got 'abc'"):
        registry.from_table("sink", {"type": "collect", "queue": "abc"}, "sinks[0]", "x.toml")
    with pytest.raises(ConfigError, match=r"^x.toml: sources\[0\].type: expected a string, got 3"):
        registry.from_table("source", {"type": 3}, "sources[0]", "x.toml")
    with pytest.raises(ConfigError, match=r"^x.toml: sources\[0\].port: must be at most 65535, got 65536"):
        registry.from_table("source", {"type": "sensors+udp", "port": 65536}, "sources[0]", "x.toml")
    assert registry.from_table("source", {"type": "sensors+udp", "port": 65535}, "sources[0]", "x.toml").port == 65535

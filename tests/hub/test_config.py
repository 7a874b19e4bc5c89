"""TOML configuration: every example in configs/ builds; bad files are refused with file, key and reason."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from _entrypoints import BUILTIN_SINKS, BUILTIN_SOURCES, ROOT, SCHEME_ALIASES, TEST_SINKS, TEST_SOURCES, TESTS, make_dist

from axisbridge.cli.defaults import DEFAULT_TOML
from axisbridge.data import demo_path
from axisbridge.errors import ConfigError
from axisbridge.hub.config import build_config, load_config, parse_config, read_config
from axisbridge.plugin import registry
from axisbridge.plugin.base import Sink, Source
from axisbridge.plugin.options import Option

CONFIGS = sorted((ROOT / "configs").glob("*.toml"))
"""Built-in sources under a second scheme: the example configs show the first."""


@pytest.fixture
def test_plugins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(make_dist(tmp_path / "site", "axisbridge_testplugins", TEST_SOURCES, TEST_SINKS)))
    monkeypatch.syspath_prepend(str(TESTS))


def write(tmp_path: Path, text: str, name: str = "x.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_every_example_config_builds_every_plugin(path: Path) -> None:
    cfg = load_config(path)
    assert cfg.sources or cfg.sinks
    for plugin in cfg.sources or []:
        assert isinstance(plugin, Source)
    for plugin in cfg.sinks or []:
        assert isinstance(plugin, Sink)
    # every key of every table is an option the plugin declares (from_options would refuse others)
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    for kind, group in (("source", "sources"), ("sink", "sinks")):
        for table in data.get(group, []):
            cls = registry.load_plugin(kind, table["type"])
            assert set(table) - {"type", "name"} <= set(cls.OPTIONS), (path.name, table["type"])


def test_configs_cover_every_builtin_plugin() -> None:
    sources, sinks = set(), set()
    for path in CONFIGS:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        sources |= {t["type"] for t in data.get("sources", [])}
        sinks |= {t["type"] for t in data.get("sinks", [])}
    assert BUILTIN_SOURCES <= sources, BUILTIN_SOURCES - sources
    assert BUILTIN_SINKS <= sinks, BUILTIN_SINKS - sinks
    assert set(registry.available("source")) >= BUILTIN_SOURCES | set(SCHEME_ALIASES)
    for alias, shown in SCHEME_ALIASES.items():
        assert set(registry.load_source(alias).OPTIONS) == set(registry.load_source(shown).OPTIONS), alias


def test_configs_default_is_the_embedded_default() -> None:
    assert (ROOT / "configs" / "default.toml").read_text(encoding="utf-8") == DEFAULT_TOML
    data = tomllib.loads(DEFAULT_TOML)
    assert [t["type"] for t in data["sources"]] == ["replay"]
    assert data["sources"][0]["loop"] is True and data["sources"][0]["speed"] == 1.0
    assert [(t["type"], t["host"], t["port"]) for t in data["sinks"]] == [("zmq+tcp", "127.0.0.1", 7100), ("osc", "127.0.0.1", 39539)]


def test_demo_token_and_hub_table(tmp_path: Path, test_plugins: None) -> None:
    p = write(
        tmp_path, '[hub]\nstatus_interval = 0.5\n[[sources]]\ntype = "gen"\nactor = "@demo"\nname = "suit"\n[[sinks]]\ntype = "collect"\n'
    )
    cfg = load_config(p)
    assert cfg.hub["status_interval"] == 0.5 and cfg.hub["skeleton_interval"] == 1.0
    assert cfg.sources[0].actor == str(demo_path())
    assert cfg.sources[0].name == "suit"
    assert len(cfg.sinks) == 1


def test_missing_tables_are_none_and_empty_sinks_allowed(tmp_path: Path, test_plugins: None) -> None:
    cfg = load_config(write(tmp_path, '[[sources]]\ntype = "gen"\n'))
    assert cfg.sinks is None and len(cfg.sources) == 1
    cfg = load_config(write(tmp_path, "sinks = []\n"))
    assert cfg.sources is None and cfg.sinks == []


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[[sinks]]\ntype = "zmq+tcp"\n[[sinks]]\ntype = "zmq+tcp"\nport = "abc"\n',
            "x.toml: sinks[1].port: expected an integer, got 'abc'",
        ),
        ('[[sources]]\ntype = "gen"\nrate = 10\nspeed = 2\n', "x.toml: sources[0].speed: unknown option for gen (known: actor, calc"),
        ('[[sources]]\nactor = "a"\n', "x.toml: sources[0].type: required key is missing"),
        ('[[sources]]\ntype = "nosuch"\n', "x.toml: sources[0].type: unknown source 'nosuch' (known sources: "),
        ('[[sinks]]\ntype = "collect"\nqueue = 0\n', "x.toml: sinks[0].queue: must be at least 1, got 0"),
        ('[[sinks]]\ntype = "collect"\nfail = "maybe"\n', "x.toml: sinks[0].fail: expected a boolean"),
        ("[[sources]]\n", "x.toml: sources[0].type: required key is missing"),
        ('sources = "replay"\n', "x.toml: sources: expected an array of tables"),
        ("sources = []\n", "x.toml: sources: empty"),
        ("[output]\nport = 1\n", "x.toml: output: unknown key (known: hub, sources, sinks)"),
        ("[hub]\nstatus_intervall = 1\n", "x.toml: hub.status_intervall: unknown hub option (known: status_interval"),
        ("[hub]\nstatus_interval = 5\n", "x.toml: hub.status_interval: must be at most 1.0, got 5.0"),
        ('[hub]\nstatus_interval = "fast"\n', "x.toml: hub.status_interval: expected a number, got 'fast'"),
        ('[hub]\ncalc_bones = "fingers"\n', "x.toml: hub.calc_bones: must be one of all, body, got 'fingers'"),
        ("hub = 3\n", "x.toml: hub: expected a table"),
        # raised by the plugin itself, named by the table it came from
        (
            '[[sinks]]\ntype = "zmq+tcp"\n[[sinks]]\ntype = "zmq+tcp"\nport = 70000\n',
            "x.toml: sinks[1].port: port must be 0..65535, got 70000",
        ),
        ('[[sinks]]\ntype = "zmq+tcp"\nport = 7100.9\n', "x.toml: sinks[0].port: expected an integer, got 7100.9"),
        ("[hub]\ndrain_timeout = inf\n", "x.toml: hub.drain_timeout: expected a finite number, got inf"),
    ],
)
def test_bad_values_name_file_key_and_reason(tmp_path: Path, test_plugins: None, text: str, message: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(info.value).startswith(str(p.parent) + "/" + message), str(info.value)


def test_syntax_errors_give_file_and_line(tmp_path: Path) -> None:
    p = write(tmp_path, '[[sources]]\ntype = "replay"\npath = walk.bvh\n')
    with pytest.raises(ConfigError) as info:
        load_config(p)
    assert str(info.value).startswith(f"{p}:3: TOML syntax error: ")
    assert "column" in str(info.value) and "\n" not in str(info.value)


def test_a_byte_order_mark_is_not_toml_syntax(tmp_path: Path) -> None:
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf[hub]\ndrain_timeout = 1.5\n")  # as some Windows editors save UTF-8
    assert read_config(p)["hub"]["drain_timeout"] == 1.5


def test_a_number_option_takes_a_fraction_from_a_uri() -> None:
    opt = Option(float, 0.0)
    assert opt.convert("1/120") == 1 / 120 and opt.convert(0.5) == 0.5 and Option(int, 0).convert(7100.0) == 7100
    for bad in ("1/0", "1/x", "nan"):
        with pytest.raises(ValueError, match="number"):
            opt.convert(bad)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml: no such config file"):
        load_config("nope.toml")


def test_parse_and_build_from_text(test_plugins: None) -> None:
    cfg = build_config(parse_config('[[sources]]\ntype = "gen"\nrate = 30\n', "inline"), "inline")
    assert cfg.sources[0].rate == 30.0 and cfg.path == "inline"

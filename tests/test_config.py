import dataclasses
import typing

import pytest

from fgslam.config import (
    CONFIG_DIR,
    ConfigError,
    absolute_paths,
    config_path,
    load_config,
    packaged_configs,
    parse_yaml,
)
from fgslam.data import KINDS, READERS
from fgslam.plugins.loading import BUILTINS, resolve_factory
from fgslam.settings.sections import PLUGINS_SECTION, SECTIONS, RunSettings


def test_dataset_configs_fit_the_schema():
    for name in ["tum", "replica", "scannet", "synthetic", "folder"]:
        cfg = load_config(CONFIG_DIR / f"{name}.yaml")
        assert cfg["data"]["kind"] == name
    for name in packaged_configs():       # every value of every packaged config passes its settings' checks
        load_config(name)


def _declared(cls) -> dict:
    """The keys a settings class declares: a field's name -> its subsection's keys, or None for a value."""
    hints = typing.get_type_hints(cls)
    return {f.name: _declared(hints[f.name]) if dataclasses.is_dataclass(hints[f.name]) else None
            for f in dataclasses.fields(cls)}


def _dotted(tree: dict, prefix: str = "") -> set[str]:
    keys = set()
    for key, value in tree.items():
        keys |= _dotted(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key}
    return keys


def test_every_key_of_base_yaml_is_a_settings_field_and_every_field_a_key():
    base = parse_yaml((CONFIG_DIR / "base.yaml").read_text())
    graph = {"plugins": None, **{name: _declared(resolve_factory(name).Settings) for name in BUILTINS}}
    declared = {**_declared(RunSettings), **{name: _declared(cls) for name, cls in SECTIONS.items()},
                PLUGINS_SECTION: graph}
    assert sorted(_dotted(base) - _dotted(declared)) == [], "keys of base.yaml no settings class declares"
    assert sorted(_dotted(declared) - _dotted(base)) == [], "settings fields without a key in base.yaml"
    assert not [f for cls in SECTIONS.values() for f in dataclasses.fields(cls)
                if f.default is not dataclasses.MISSING], "defaults belong in base.yaml"


def test_every_dataset_kind_has_a_reader():
    assert set(KINDS) == set(READERS)


def test_overrides_are_typed():
    cfg = load_config(CONFIG_DIR / "tum.yaml", ["tracking.window=12", "data.size=[640, 480]",
                                                 "fusion.eta=1", "mapping.enabled=false"])
    assert cfg["tracking"]["window"] == 12
    assert cfg["data"]["size"] == [640, 480]
    assert cfg["fusion"]["eta"] == 1.0 and isinstance(cfg["fusion"]["eta"], float)
    assert cfg["mapping"]["enabled"] is False


@pytest.mark.parametrize("override, message", [
    ("tracking.windw=3", "unknown key 'tracking.windw'"),
    ("tracking.window=abc", "tracking.window expects int"),
    ("mapping.enabled=3", "mapping.enabled expects true/false"),
    ("tracking=3", "tracking is a section"),
    ("nokey", "expected key=value"),
])
def test_bad_overrides_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        load_config(None, [override])


def test_unknown_key_in_file_names_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("data:\n  sise: [1, 2]\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: unknown key 'data.sise'"):
        load_config(bad)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


def test_on_off_stay_strings():
    cfg = load_config(None, ["viz.rerun=off", "mapping.enabled=true"])
    assert cfg["viz"]["rerun"] == "off" and cfg["mapping"]["enabled"] is True


def test_configs_are_found_by_name_or_by_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                        # nowhere near the checkout
    for name in ("tum", "tum.yaml", str(CONFIG_DIR / "tum.yaml")):
        assert config_path(name) == CONFIG_DIR / "tum.yaml"
        assert load_config(name)["data"]["kind"] == "tum"
    (tmp_path / "tum.yaml").write_text("data:\n  kind: folder\n")  # a file of that name here wins
    assert load_config("tum.yaml")["data"]["kind"] == "folder"
    with pytest.raises(ConfigError, match="packaged configs: base, folder, .*tum"):
        load_config("tum-nope")
    with pytest.raises(ConfigError, match="config file not found: elsewhere/tum.yaml"):
        load_config("elsewhere/tum.yaml")           # a path that does not exist is not a name


def test_saved_paths_are_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "weights.pth").write_bytes(b"")
    cfg = absolute_paths(load_config("tum", ["data.path=data/seq", "out=runs/a", "tracking.weights=weights.pth",
                                             "mono.weights=depth-anything/Depth-Anything-V2-Small-hf"]))
    assert cfg["data"]["path"] == str(tmp_path / "data" / "seq")
    assert cfg["out"] == str(tmp_path / "runs" / "a")
    assert cfg["tracking"]["weights"] == str(tmp_path / "weights.pth")
    assert cfg["mono"]["weights"] == "depth-anything/Depth-Anything-V2-Small-hf"   # a hub id stays one
    assert cfg["tracking"]["trajectory_file"] is None


def test_a_plugin_section_is_merged_for_its_plugin_to_check():
    cfg = load_config(None, ["graph.odometry.sigma=0.3", "graph.odometry.mode=2d",
                             "graph.plugins=[plugin_fixtures:odometry]"])
    assert cfg["graph"]["odometry"] == {"sigma": 0.3, "mode": "2d"}
    with pytest.raises(ConfigError, match=r"graph.odometry would be a graph plug-in's section"):
        load_config(None, ["graph.odometry=3"])
    with pytest.raises(ConfigError, match="unknown key 'tracking.odometry'"):
        load_config(None, ["tracking.odometry.sigma=1"])

import pytest

from fgslam.config import CHOICES, CONFIG_DIR, ConfigError, absolute_paths, config_path, load_config
from fgslam.data import KINDS


def test_dataset_configs_fit_the_schema():
    for name in ["tum", "replica", "scannet", "synthetic", "folder"]:
        cfg = load_config(CONFIG_DIR / f"{name}.yaml")
        assert cfg["data"]["kind"] == name


def test_every_dataset_kind_is_a_data_kind_choice():
    assert set(CHOICES["data.kind"]) == {None, *KINDS}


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

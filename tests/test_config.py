import pytest

from fgslam.config import CONFIG_DIR, ConfigError, load_config


def test_dataset_configs_fit_the_schema():
    for name in ["tum", "replica", "scannet", "synthetic", "folder"]:
        cfg = load_config(CONFIG_DIR / f"{name}.yaml")
        assert cfg["data"]["kind"] == name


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

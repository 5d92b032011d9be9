"""Config files on disk: the packaged configs' folder, YAML 1.2 read and written, a run's saved config.yaml read
with base.yaml's defaults. Below `fgslam.config`, which checks what it loads through the sections' settings, so
that modules those settings import (`fgslam.rundir`) read and write config files without an import cycle.
"""
from __future__ import annotations

import copy
import re
from importlib.resources import files
from pathlib import Path

import yaml

from fgslam.errors import ConfigError

CONFIG_DIR = Path(str(files("fgslam") / "configs"))


class _Yaml12Loader(yaml.SafeLoader):
    """YAML 1.2 booleans: only true/false. PyYAML's 1.1 rules turn `off`, `on`, `yes`, `no` into
    booleans, which breaks string options such as `viz.rerun: off`."""


_Yaml12Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))


def parse_yaml(text: str):
    return yaml.load(text, Loader=_Yaml12Loader)


def read_yaml(path: Path) -> dict:
    """A config file's mapping (ConfigError naming the file when it is missing, not YAML or not a mapping)."""
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = parse_yaml(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def saved_config(path: Path) -> dict:
    """A run's config.yaml, with base.yaml's value for every key it lacks: a run written before a key existed
    reads as if it had had the key's default (a file that is not a mapping comes back as it is, for the caller to
    refuse)."""
    saved = parse_yaml(Path(path).read_text())         # YAML 1.2 booleans, as every config is read
    return _with_defaults(read_yaml(CONFIG_DIR / "base.yaml"), saved) if isinstance(saved, dict) else saved


def _with_defaults(base: dict, saved: dict) -> dict:
    out = dict(saved)
    for key, value in base.items():
        if key not in out:
            out[key] = copy.deepcopy(value)
        elif isinstance(value, dict) and isinstance(out[key], dict):
            out[key] = _with_defaults(value, out[key])
    return out


def dump(cfg: dict) -> str:
    return yaml.safe_dump(cfg, sort_keys=False)

"""Configuration: `configs/base.yaml` + one dataset file + CLI `key=value` overrides.

The configs ship inside the package (`fgslam/configs`, `configs/` in a checkout links there), so
`--config tum` works wherever fgslam is installed; `--config` also takes any file path.

The base file is the schema: every settable key appears there, with its default and a value whose type the
overrides must match (null in the base admits any type). Unknown keys, in a file or on the command
line, are an error that names the key, so a typo never silently falls back to a default. The one exception is
a graph plug-in's own section, `graph.<name>` of a `package.module:name` in `graph.plugins`, which its plug-in's
settings class checks instead (fgslam/plugins/loading.py). Every section is then read into its typed settings
(fgslam/settings/sections.py), so a value out of its range fails here too, naming the key, before a run starts.
"""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from fgslam.config_files import CONFIG_DIR, parse_yaml, read_yaml
from fgslam.errors import ConfigError

# keys holding file or folder paths: the saved config.yaml has them absolute (weights only when they exist
# locally: otherwise they may be a hub id)
PATH_KEYS = ("out", "data.path", "data.camera_file", "tracking.trajectory_file", "mono.path",
             "graph.sparse_depth.folder", "graph.position_prior.file")
WEIGHT_KEYS = ("tracking.weights", "mono.weights")
# where keys that base.yaml does not list are a plug-in's own settings (graph.<name>.*)
PLUGIN_SECTIONS = "graph."


def _check_type(key: str, value: Any, reference: Any, origin: str) -> Any:
    """Return `value` if it may replace `reference`; ints widen to floats."""
    if reference is None or value is None:
        return value
    if isinstance(reference, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{origin}: {key} expects true/false, got {value!r}")
        return value
    if isinstance(reference, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(reference, int) and isinstance(value, bool):
        raise ConfigError(f"{origin}: {key} expects an integer, got {value!r}")
    if isinstance(reference, (list, tuple)) and isinstance(value, (list, tuple)):
        return list(value)
    if not isinstance(value, type(reference)):
        raise ConfigError(
            f"{origin}: {key} expects {type(reference).__name__} (like {reference!r}), got {value!r}")
    return value


def merge(base: dict, update: dict, origin: str, prefix: str = "", schema: dict | None = None) -> dict:
    """Deep-merge `update` into a copy of `base`, refusing keys the `schema` (default: `base`) does not define,
    but for the sections of plug-ins under `graph` (PLUGIN_SECTIONS), which are merged unchecked."""
    schema = base if schema is None else schema
    out = copy.deepcopy(base)
    for key, value in update.items():
        full = f"{prefix}{key}"
        if key not in schema and prefix == PLUGIN_SECTIONS:
            if not isinstance(value, dict):
                raise ConfigError(f"{origin}: {full} would be a graph plug-in's section "
                                  f"({full}.KEY=VALUE), got {value!r}")
            out[key] = _merged(out.get(key, {}), value)
        elif key not in schema:
            known = ", ".join(sorted(schema)) or "none"
            raise ConfigError(f"{origin}: unknown key '{full}' (known here: {known})")
        elif isinstance(schema[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{origin}: {full} is a section, got {value!r}")
            out[key] = merge(base[key], value, origin, full + ".", schema[key])
        else:
            out[key] = _check_type(full, value, schema[key], origin)
    return out


def _merged(base: dict, update: dict) -> dict:
    """`update` deep-merged into a copy of `base`, unchecked (a plug-in's settings check it)."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split `a.b.c=value` into (['a','b','c'], YAML-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}': expected key=value")
    key, raw = text.split("=", 1)
    if not key:
        raise ConfigError(f"override '{text}': empty key")
    try:
        value = parse_yaml(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.split("."), value


def nested(path: list[str], value: Any) -> dict:
    out: Any = value
    for part in reversed(path):
        out = {part: out}
    return out


def packaged_configs() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def config_path(config: str | Path) -> Path:
    """`config` as a file (absolute, or relative to the working directory), else as the name of a packaged
    config (`tum` or `tum.yaml`)."""
    path = Path(config).expanduser()
    if path.is_file():
        return path.resolve()
    named = CONFIG_DIR / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    if len(path.parts) == 1 and named.is_file():
        return named
    raise ConfigError(f"config file not found: {config} (a path, or one of the packaged configs: "
                      f"{', '.join(packaged_configs())})")


def load_config(config: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                base: str | Path | None = None) -> dict:
    """Resolve base + dataset config (a path or a packaged name) + overrides into one plain dict, every section
    of it checked by its settings (ConfigError naming the first bad key)."""
    from fgslam.settings.sections import check_config  # here: the sections' settings import most of fgslam

    base_path = Path(base) if base else CONFIG_DIR / "base.yaml"
    cfg = schema = read_yaml(base_path)
    if config is not None:
        path = config_path(config)
        if path.resolve() != base_path.resolve():
            cfg = merge(cfg, read_yaml(path), str(path), schema=schema)
    for text in overrides:
        keys, value = parse_override(text)
        cfg = merge(cfg, nested(keys, value), f"override '{text}'", schema=schema)
    check_config(cfg)
    return cfg


def absolute_paths(cfg: dict) -> dict:
    """`cfg` with its path keys made absolute (against the working directory), so that a saved config.yaml
    means the same from anywhere (`fgslam eval` run elsewhere)."""
    for dotted in PATH_KEYS + WEIGHT_KEYS:
        *parents, last = dotted.split(".")
        node = cfg
        for part in parents:
            node = node[part]
        value = node[last]
        if isinstance(value, str) and value and (dotted in PATH_KEYS or Path(value).expanduser().exists()):
            node[last] = str(Path(value).expanduser().resolve())
    return cfg

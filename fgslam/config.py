"""Configuration: `configs/base.yaml` + one dataset file + CLI `key=value` overrides.

The configs ship inside the package (`fgslam/configs`, `configs/` in a checkout links there), so
`--config tum` works wherever fgslam is installed; `--config` also takes any file path.

The base file is the schema: every settable key appears there, with a value whose type the
overrides must match (null in the base admits any type). Unknown keys, in a file or on the command
line, are an error that names the key, so a typo never silently falls back to a default.
"""
from __future__ import annotations

import copy
import re
from importlib.resources import files
from pathlib import Path
from typing import Any

import yaml

from fgslam.errors import ConfigError

CONFIG_DIR = Path(str(files("fgslam") / "configs"))
# keys holding file or folder paths: the saved config.yaml has them absolute (weights only when they exist
# locally: otherwise they may be a hub id)
PATH_KEYS = ("out", "data.path", "tracking.trajectory_file", "mono.path", "graph.sparse_depth.folder",
             "graph.position_prior.file")
WEIGHT_KEYS = ("tracking.weights", "mono.weights")
# keys with a closed set of values (base.yaml's comments say what each means), checked when a config is loaded
# so that a typo fails before a run starts, naming the key
CHOICES = {
    "device": ("cpu", "cuda"),
    "data.kind": (None, "tum", "replica", "scannet", "folder", "synthetic"),
    "tracking.source": ("slam", "gt", "file"),
    "tracking.flow": ("dis", "spynet", "raft"),
    "tracking.flow_preset": ("ultrafast", "fast", "medium", "fine"),
    "tracking.flow_model": ("small", "large"),
    "tracking.warmup_init": ("flow", "essential", "auto"),
    "tracking.mode": ("dba", "dspo", "joint"),
    "tracking.nonkeyframes": ("smooth", "refine", "interpolate"),
    "mono.kind": ("none", "pydnet", "dpt", "depth_anything", "files", "simulated"),
    "mono.output": (None, "depth", "disparity"),
    "fusion.mode": ("confidence", "splatslam", "mv", "mono"),
    "fusion.weights": ("linear", "calibrated", "agreement"),
    "fusion.prior_align": ("global", "local"),
    "mapping.backend": ("torch", "cpu", "gsplat"),
    "pipeline.mode": ("sequential", "async"),
    "refine.resolution": ("native", "run"),
    "refine.poses": ("fixed", "refine"),
    "refine.views": ("keyframes", "all"),
    "eval.align": ("sim3", "se3", "none"),
    "eval.lpips_net": ("alex", "vgg", "squeeze"),
}
# numeric keys with a lower bound: (bound, whether the bound itself is allowed)
MINIMA = {
    "data.rolling_shutter": (0.0, True), "data.depth_scale": (0.0, False), "data.pixels": (1, True),
    "tracking.stride": (1, True), "tracking.warmup": (2, True), "tracking.window": (2, True),
    "tracking.motion_threshold": (0.0, False), "tracking.trajectory_max_diff": (0.0, False),
    "mapping.iters_per_keyframe": (0, True), "mapping.final_iters": (0, True), "mapping.downsample": (1, True),
    "eval.max_diff": (0.0, False), "eval.mesh_samples": (1, True), "eval.mesh_threshold": (0.0, False),
    "graph.sparse_depth.samples": (1, True), "graph.sparse_depth.sigma": (0.0, False),
    "graph.sparse_depth.png_scale": (0.0, False), "graph.position_prior.sigma": (0.0, False),
    "graph.position_prior.max_gap": (0.0, False), "graph.position_prior.min_spread": (0.0, True),
    "refine.iterations_per_view": (0.0, False), "refine.budget_s": (0.0, False), "refine.lr_pose": (0.0, False),
}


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


def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = parse_yaml(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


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


def merge(base: dict, update: dict, origin: str, prefix: str = "") -> dict:
    """Deep-merge `update` into a copy of `base`, refusing keys the base does not define."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        full = f"{prefix}{key}"
        if key not in base:
            known = ", ".join(sorted(base)) or "none"
            raise ConfigError(f"{origin}: unknown key '{full}' (known here: {known})")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"{origin}: {full} is a section, got {value!r}")
            out[key] = merge(base[key], value, origin, full + ".")
        else:
            out[key] = _check_type(full, value, base[key], origin)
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
    """Resolve base + dataset config (a path or a packaged name) + overrides into one plain dict."""
    base_path = Path(base) if base else CONFIG_DIR / "base.yaml"
    cfg = _read_yaml(base_path)
    if config is not None:
        path = config_path(config)
        if path.resolve() != base_path.resolve():
            cfg = merge(cfg, _read_yaml(path), str(path))
    for text in overrides:
        keys, value = parse_override(text)
        cfg = merge(cfg, nested(keys, value), f"override '{text}'")
    check_values(cfg)
    return cfg


def check_values(cfg: dict) -> None:
    """Raise ConfigError naming the key for a value outside its CHOICES or under its MINIMA."""
    for dotted, allowed in CHOICES.items():
        value = get(cfg, dotted)
        if value not in allowed:
            names = " | ".join("null" if a is None else str(a) for a in allowed)
            raise ConfigError(f"{dotted}: expected one of {names}, got {value!r}")
    for dotted, (bound, inclusive) in MINIMA.items():
        value = get(cfg, dotted)
        if value is not None and (value < bound or (value == bound and not inclusive)):
            raise ConfigError(f"{dotted}: expected {'>=' if inclusive else '>'} {bound}, got {value!r}")
    plugins = get(cfg, "graph.plugins")
    if not all(isinstance(entry, str) and entry for entry in plugins):
        raise ConfigError(f"graph.plugins: expected a list of names (sparse_depth, position_prior, "
                          f"package.module:factory), got {plugins!r}")
    rerun = get(cfg, "viz.rerun")
    if rerun not in ("off", "save", "spawn") and not str(rerun).startswith("connect"):
        raise ConfigError(f"viz.rerun: expected off | save | spawn | connect ADDR, got {rerun!r}")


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


def get(cfg: dict, dotted: str) -> Any:
    """Read `a.b.c` from a nested config."""
    node: Any = cfg
    for part in dotted.split("."):
        node = node[part]
    return node


def dump(cfg: dict) -> str:
    return yaml.safe_dump(cfg, sort_keys=False)

"""A sweep spec (YAML) read into the list of runs it stands for.

Every combination of dataset x config x override-grid value x repeat is one run, and each run is
exactly one `fgslam run` command line (`Run.argv`): a batch run and the same `fgslam run` give the
same run directory. Run names are built from the labels of what varies, so they are stable across
invocations (the resume check relies on that) and readable in `ls`.

Everything that can be checked without running is checked here, before anything starts: unknown keys
(in the spec, a dataset entry or the config overrides), wrong types, unknown configs, `fgslam run`
flags the batch sets itself. Errors name the spec file and the entry. A dataset path is not checked
here: on a cluster only the workers may see it, and a run on a missing path fails on its own, as a row.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fgslam.arguments import config_from_cli, parse_args
from fgslam.config import config_path, parse_yaml
from fgslam.errors import ConfigError

SPEC_KEYS = {"datasets", "config", "overrides", "repeats", "vary_seed", "args", "num_cpus", "out", "table"}
DATASET_KEYS = {"path", "synth", "frames", "name", "overrides"}
BATCH_FLAGS = ("config", "data", "out", "frames")          # `fgslam run` flags the spec's own keys set
DEFAULT_TABLE = ("ate_rmse_m", "are_orient_rmse_deg", "ate_static_m", "psnr_kf", "num_keyframes", "runtime_s")


class SpecError(ConfigError):
    """A sweep that cannot run as asked: a spec entry that does not fit (the message names the file and the
    entry), or no Ray to run it on."""


@dataclass(frozen=True)
class Scene:
    """A synthetic dataset the sweep renders itself (`fgslam synth` with `flags`) into `folder`."""

    name: str
    entry: str
    flags: tuple[str, ...]
    folder: Path


@dataclass(frozen=True)
class Run:
    """One run of the sweep: `fgslam <argv>` writes `folder`."""

    name: str
    entry: str                               # where it comes from in the spec, for error messages
    dataset: str
    config: str
    overrides: tuple[tuple[str, Any], ...]   # this run's values of the override grid
    repeat: int
    argv: tuple[str, ...]
    folder: Path
    scene: Scene | None = None

    @property
    def overrides_text(self) -> str:
        return " ".join(f"{key}={yaml_value(value)}" for key, value in self.overrides)


@dataclass(frozen=True)
class Column:
    """A column of results.md: a metrics.json key, its header and the factor its values are shown with."""

    metric: str
    label: str
    scale: float = 1.0


@dataclass(frozen=True)
class Spec:
    path: Path
    out: Path            # the sweep folder
    runs: list[Run]
    num_cpus: float      # Ray CPUs per run
    table: list[Column]


def yaml_value(value: Any) -> str:
    """`value` as the right-hand side of a `key=value` override (YAML flow style, so it parses back equal)."""
    return yaml.safe_dump([value], default_flow_style=True, width=10**6).strip()[1:-1]


def _label(text: str) -> str:
    """`text` as part of a folder name: letters, digits and `._=+-` only."""
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "_"


def _fail(spec: Path, where: str, message: str) -> SpecError:
    return SpecError(f"{spec}: {where}: {message}")


def _read(path: Path) -> dict:
    if not path.is_file():
        raise SpecError(f"batch spec not found: {path}")
    try:
        data = parse_yaml(path.read_text())
    except yaml.YAMLError as exc:
        raise SpecError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise SpecError(f"{path}: expected a mapping at the top level")
    unknown = sorted(set(data) - SPEC_KEYS)
    if unknown:
        raise _fail(path, f"unknown key '{unknown[0]}'", f"known keys: {', '.join(sorted(SPEC_KEYS))}")
    if not data.get("datasets") or not isinstance(data["datasets"], list):
        raise _fail(path, "datasets", "a list of at least one {path: ...} or {synth: {...}} entry is required")
    return data


def _as_list(value: Any) -> list:
    return list(value) if isinstance(value, list | tuple) else [value]


def _flags(mapping: dict) -> list[str]:
    """{frames: 12, loop: true} -> ['--frames', '12', '--loop'] (true: a bare flag, false: left out)."""
    out = []
    for key, value in mapping.items():
        flag = "--" + str(key).replace("_", "-")
        if value is True:
            out.append(flag)
        elif value is not False and value is not None:
            out += [flag, str(value)]
    return out


def parse_cli(argv: list[str]) -> argparse.Namespace:
    """The fgslam CLI's own reading of `argv`; its usage errors as a ConfigError."""
    usage = io.StringIO()
    try:
        with contextlib.redirect_stderr(usage):
            return parse_args(argv)
    except SystemExit:
        message = usage.getvalue().strip().splitlines()[-1].removeprefix("fgslam: error: ")
        raise ConfigError(f"fgslam {argv[0]}: {message}") from None


def _scene(spec: Path, entry: str, synth: Any, name: str | None, scenes_dir: Path) -> Scene:
    if not isinstance(synth, dict):
        raise _fail(spec, entry, f"synth expects the flags of `fgslam synth` as a mapping, got {synth!r}")
    flags = _flags(synth)
    name = name or "synth-" + "-".join(f"{k}{'' if v is True else v}" for k, v in synth.items() if v is not False)
    folder = scenes_dir / _label(name)
    try:
        parse_cli(["synth", "--out", str(folder), *flags])
    except ConfigError as exc:
        raise _fail(spec, f"{entry}.synth", str(exc)) from None
    return Scene(_label(name), entry, tuple(flags), folder)


def _grid(spec: Path, overrides: Any) -> list[tuple[tuple[str, Any], ...]]:
    """Every combination of the override grid (a scalar is a grid of one value)."""
    if overrides is None:
        return [()]
    if not isinstance(overrides, dict):
        raise _fail(spec, "overrides", f"expected a mapping of key: [values], got {overrides!r}")
    keys = list(overrides)
    return [tuple(zip(keys, values)) for values in itertools.product(*(_as_list(overrides[k]) for k in keys))]


def _override_labels(keys: list[str]) -> dict[str, str]:
    """The shortest readable name of each grid key: its last part, unless two keys share it."""
    last = [key.rsplit(".", 1)[-1] for key in keys]
    return {key: short if last.count(short) == 1 else key for key, short in zip(keys, last)}


def _check_args(spec: Path, args: list[str]) -> None:
    try:
        parsed = parse_cli(["run", *args])
    except ConfigError as exc:
        raise _fail(spec, "args", str(exc)) from None
    taken = [flag for flag in BATCH_FLAGS if getattr(parsed, flag) is not None]
    if taken:
        raise _fail(spec, "args", f"--{taken[0]} is set by the spec itself (datasets, config, --out), not in args")


def _resolve_config(spec: Path, config: Any, where: str) -> Path:
    if not isinstance(config, str):
        raise _fail(spec, where, f"expected a config name or path, got {config!r}")
    try:
        return config_path(config)
    except ConfigError as exc:
        raise _fail(spec, where, str(exc)) from None


def _table(spec: Path, table: Any) -> list[Column]:
    columns = []
    for i, item in enumerate(_as_list(table if table is not None else list(DEFAULT_TABLE))):
        if isinstance(item, str):
            columns.append(Column(item, item))
        elif isinstance(item, dict) and "metric" in item and set(item) <= {"metric", "label", "scale"}:
            columns.append(Column(item["metric"], item.get("label", item["metric"]), float(item.get("scale", 1.0))))
        else:
            raise _fail(spec, f"table[{i}]", f"expected a metrics.json key or {{metric, label, scale}}, got {item!r}")
    return columns


@dataclass(frozen=True)
class _Dataset:
    label: str
    path: Path
    frames: str | None
    overrides: dict
    scene: Scene | None


def _dataset(spec: Path, where: str, entry: Any, scenes_dir: Path) -> _Dataset:
    """One entry of `datasets`, checked."""
    if not isinstance(entry, dict):
        raise _fail(spec, where, f"expected a mapping with path or synth, got {entry!r}")
    unknown = sorted(set(entry) - DATASET_KEYS)
    if unknown:
        raise _fail(spec, where, f"unknown key '{unknown[0]}' (known: {', '.join(sorted(DATASET_KEYS))})")
    if ("path" in entry) == ("synth" in entry):
        raise _fail(spec, where, "give exactly one of path (a dataset on disk) or synth (`fgslam synth` flags)")
    scene = _scene(spec, where, entry["synth"], entry.get("name"), scenes_dir) if "synth" in entry else None
    path = scene.folder if scene else Path(str(entry["path"])).expanduser().resolve()
    frames = entry.get("frames")
    if frames is not None and not isinstance(frames, str):
        raise _fail(spec, f"{where}.frames", f"expected a quoted string 'A:B[:S]', got {frames!r}")
    fixed = entry.get("overrides") or {}
    if not isinstance(fixed, dict):
        raise _fail(spec, f"{where}.overrides", f"expected a mapping of key: value, got {fixed!r}")
    label = _label(entry.get("name") or path.name) + (f".f{frames.replace(':', '-')}" if frames else "")
    return _Dataset(label, path, frames, fixed, scene)


def load_spec(path: str | Path, out: str | Path | None = None) -> Spec:
    """The runs of the spec at `path`; relative paths in it are taken from the working directory, as on the
    command line. `out` (the --out flag) wins over the spec's `out`, whose default is runs/<spec name>."""
    path = Path(path)
    data = _read(path)
    out = Path(out or data.get("out") or Path("runs") / path.stem).resolve()
    repeats, num_cpus, vary_seed = data.get("repeats", 1), data.get("num_cpus", 1), data.get("vary_seed", True)
    if not isinstance(repeats, int) or isinstance(repeats, bool) or repeats < 1:
        raise _fail(path, "repeats", f"expected an integer >= 1, got {repeats!r}")
    if not isinstance(num_cpus, int | float) or isinstance(num_cpus, bool) or num_cpus <= 0:
        raise _fail(path, "num_cpus", f"expected a number > 0, got {num_cpus!r}")
    if not isinstance(vary_seed, bool):
        raise _fail(path, "vary_seed", f"expected true or false, got {vary_seed!r}")
    args = [str(a) for a in _as_list(data.get("args") or [])]
    _check_args(path, args)
    config = data.get("config", "base")
    configs = ([_resolve_config(path, c, f"config[{i}]") for i, c in enumerate(config)] if isinstance(config, list)
               else [_resolve_config(path, config, "config")])
    grid = _grid(path, data.get("overrides"))
    labels = _override_labels([key for key, _ in grid[0]])
    datasets = [_dataset(path, f"datasets[{i}]", entry, out / "scenes") for i, entry in enumerate(data["datasets"])]

    runs = []
    for (i, ds), config, values, repeat in itertools.product(enumerate(datasets), configs, grid, range(repeats)):
        where = f"datasets[{i}]"
        varied = [_label(f"{labels[k]}={yaml_value(v)}") for k, v in values]
        name = "--".join([ds.label, _label(config.stem), *varied, f"r{repeat}"])
        folder = out / "runs" / name
        argv = ["run", "--config", str(config), "--data", str(ds.path), "--out", str(folder), "--overwrite",
                *(["--frames", ds.frames] if ds.frames else []), *args, "-q",
                *(f"{k}={yaml_value(v)}" for k, v in [*ds.overrides.items(), *values])]
        argv += _repeat_seed(path, where, argv, repeat, vary_seed)
        runs.append(Run(name, where, ds.label, config.stem, values, repeat, tuple(argv), folder, ds.scene))
    twice = [name for name, count in Counter(run.name for run in runs).items() if count > 1]
    if twice:
        raise _fail(path, "datasets", f"two runs would share the folder {twice[0]}: give the datasets distinct `name`s")
    scenes: dict[str, Scene] = {}
    for scene in (ds.scene for ds in datasets if ds.scene):
        if scenes.setdefault(scene.name, scene).flags != scene.flags:
            raise _fail(path, scene.entry, f"the scene name '{scene.name}' is also that of {scenes[scene.name].entry}, "
                        "with other synth flags: give it its own name")
    return Spec(path, out, runs, float(num_cpus), _table(path, data.get("table")))


def _repeat_seed(spec: Path, where: str, argv: list[str], repeat: int, vary: bool) -> list[str]:
    """Repeat k > 0 runs with the config's seed + k (`vary_seed: false`: the same seed, a timing spread only).
    Loading the config here also checks every override key and value, naming the entry."""
    try:
        cfg = config_from_cli(parse_cli(argv))
    except ConfigError as exc:
        raise _fail(spec, where, str(exc)) from None
    return [f"seed={cfg['seed'] + repeat}"] if vary and repeat else []

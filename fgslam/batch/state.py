"""What a sweep knows about one run directory: its `batch.json` record and whether it is finished.

`batch.json` holds the run's command line, its status (`running`, `ok`, `failed`, `interrupted`), its error
and wall time. A run counts as finished when its record says ok, `metrics.json` exists and its saved
`config.yaml` equals the config the spec resolves to now: a changed config file or override reruns it, an
interrupted one (whose partial run directory also has a metrics.json) is run again from the start, and so are
the runs on a synthetic scene that has to be rendered (again).
"""
from __future__ import annotations

import json
from pathlib import Path

import yaml

from fgslam.arguments import config_from_cli
from fgslam.batch.spec import Run, Scene, parse_cli
from fgslam.rundir import RunDir
from fgslam.runtime.files import write_json

SCENE_RECORD = "batch_scene.json"


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def read_record(folder: Path) -> dict | None:
    return read_json(RunDir(folder).batch_record)


def write_record(run: Run, status: str, error: str | None = None, wall_s: float | None = None) -> dict:
    record = {"status": status, "error": error, "wall_s": wall_s, "command": ["fgslam", *run.argv]}
    run.folder.mkdir(parents=True, exist_ok=True)         # a run whose scene failed never made its folder
    write_json(RunDir(run.folder).batch_record, record)
    return record


def resolved_config(run: Run) -> dict:
    """The config.yaml that `fgslam <run.argv>` writes."""
    from fgslam.pipeline import resolve_config
    args = parse_cli(list(run.argv))
    return resolve_config(config_from_cli(args), args.tracking_only)


def scene_ready(scene: Scene) -> bool:
    """The scene was rendered to the end with these flags (its record is written last)."""
    return read_json(scene.folder / SCENE_RECORD) == {"flags": list(scene.flags)}


def is_finished(run: Run) -> bool:
    if run.scene and not scene_ready(run.scene):          # re-rendered scenes rerun their runs
        return False
    record = read_record(run.folder)
    if not record or record["status"] != "ok" or not RunDir(run.folder).metrics.is_file():
        return False
    try:
        saved = RunDir(run.folder).read_config()
    except (FileNotFoundError, yaml.YAMLError):
        return False
    return saved == yaml.safe_load(yaml.safe_dump(resolved_config(run)))   # through YAML: tuples read back as lists

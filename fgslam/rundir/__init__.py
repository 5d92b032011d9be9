"""Output folders: one run per folder, never mixed with another run, never written into data.

`RunDir` is a run's folder: the one place the names of its files (DESIGN "CLI and outputs") are spelled,
and the readers and writers of the structured ones (config, run_info, trajectory, keyframes, metrics, map).

`claim_run_dir` takes a run's folder before anything is written: a new or empty folder, or, with
`overwrite`, one that holds only what an earlier run wrote (emptied first, so nothing of the old run
survives beside the new one); a run that stopped before its first frame is replaced without asking. A
folder inside the dataset, or one holding anything a run does not write, is refused with or without
`overwrite`. `new_folder` is the same rule for `fgslam synth`.

A run's `run_info.json` says how it ended (`status`: running, complete, interrupted, failed). It is
written with status "running" when the folder is claimed and replaced when the run ends, so a run killed
without a chance to write (SIGKILL, power loss) leaves a folder that says it is incomplete.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

from fgslam.config_files import dump, saved_config
from fgslam.errors import FgslamError, one_line
from fgslam.runtime.files import write_json, write_text


class _Entry:
    """One file or folder of a run: its name on the class (`RunDir.trajectory == "trajectory.txt"`), its path
    on a run (`RunDir(folder).trajectory == folder / "trajectory.txt"`)."""

    def __init__(self, name: str):
        self.name = name

    def __get__(self, run, owner=None):
        return self.name if run is None else run.path / self.name


class RunDir:
    """A run's folder: every entry a run (or `fgslam eval` / `export` / `refine` after it, `fgslam batch`
    around it) writes into it, and one reader and one writer per structured file. Writes are atomic."""

    config = _Entry("config.yaml")              # the resolved config
    run_info = _Entry("run_info.json")          # status, timings, counters (fgslam/rundir/outputs.py)
    log = _Entry("run.log")
    trajectory = _Entry("trajectory.txt")       # TUM format, every input frame
    keyframes = _Entry("keyframes.txt")         # TUM format, the keyframes
    map = _Entry("gaussians.ply")               # standard 3DGS PLY (mapping/ply.py) ...
    map_anchors = _Entry("gaussians.anchor.npy")    # ... its anchors' sidecar (mapping.ply.anchor_path names it)
    map_state = _Entry("map_state.npz")         # ... and what rendering it needs (mapping.mapper.Mapper.save)
    mesh = _Entry("mesh.ply")
    proxy_depth = _Entry("proxy_depth")         # NNNNN.npy per keyframe index
    renders = _Entry("renders")                 # kf_NNNNN_<kind>.png
    recording = _Entry("recording.rrd")
    mono_priors = _Entry("mono_priors")         # fgslam/priors/cache.py
    metrics = _Entry("metrics.json")
    report = _Entry("report.md")
    trajectory_plot = _Entry("trajectory.png")
    batch_record = _Entry("batch.json")
    batch_traceback = _Entry("batch_traceback.txt")
    refined = _Entry("refined")                 # `fgslam refine`'s run directory
    refine_record = _Entry("refine.json")
    EXPORT_PREFIX = "export-"                   # `fgslam export`'s folders: export-<format>
    RENDER, PROXY_RENDER = "render", "proxy_wmv"    # renders/: render | input, proxy depth | w_mv

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def export(self, to: str) -> Path:
        return self.path / f"{self.EXPORT_PREFIX}{to}"

    def proxy_depth_file(self, kf: int) -> Path:
        return self.proxy_depth / f"{kf:05d}.npy"

    def proxy_depths(self) -> dict[int, Path]:
        """The saved proxy depths by keyframe index, in keyframe order."""
        return {int(p.stem): p for p in sorted(self.proxy_depth.glob("*.npy"))}

    def render_file(self, kf: int, kind: str = RENDER) -> Path:
        return self.renders / f"kf_{kf:05d}_{kind}.png"

    def render_files(self, kind: str = RENDER) -> dict[int, Path]:
        """The renders of `kind` by keyframe index, in keyframe order."""
        return {int(p.name.split("_")[1]): p for p in sorted(self.renders.glob(f"kf_*_{kind}.png"))}

    def read_config(self) -> dict:
        """The run's config.yaml, with base.yaml's value for every key it lacks (`fgslam.config_files.saved_config`)."""
        return saved_config(self.config)

    def write_config(self, cfg: dict) -> Path:
        return write_text(self.config, dump(cfg))

    def read_run_info(self) -> dict:
        return json.loads(self.run_info.read_text())

    def write_run_info(self, info: dict) -> Path:
        return write_json(self.run_info, info)

    def read_trajectory(self):
        """(timestamps (N,), camera-to-world poses (N, 4, 4)) of every frame tracked."""
        from fgslam.data.trajectory import read_tum_trajectory
        return read_tum_trajectory(self.trajectory)

    def write_trajectory(self, timestamps, poses) -> Path:
        from fgslam.data.trajectory import write_tum_trajectory
        return write_tum_trajectory(self.trajectory, timestamps, poses)

    def read_keyframes(self):
        """(timestamps (K,), camera-to-world poses (K, 4, 4)) of the keyframes."""
        from fgslam.data.trajectory import read_tum_trajectory
        return read_tum_trajectory(self.keyframes)

    def write_keyframes(self, timestamps, poses) -> Path:
        from fgslam.data.trajectory import write_tum_trajectory
        return write_tum_trajectory(self.keyframes, timestamps, poses)

    def read_metrics(self) -> dict:
        return json.loads(self.metrics.read_text())

    def write_metrics(self, metrics: dict) -> Path:
        return write_json(self.metrics, metrics)

    def read_map(self, mapping_cfg: dict):
        """A `mapping.mapper.Mapper` holding the saved map (the run's `mapping:` section, read by its settings,
        renders it as the run did)."""
        from fgslam.settings import settings_from
        from mapping.config import MapperConfig
        from mapping.mapper import Mapper
        return Mapper.load(self.map, self.map_state, settings_from(mapping_cfg, MapperConfig, "mapping"))

    def write_map(self, mapper) -> None:
        mapper.save(self.map, self.map_state)


# the names of RunDir's entries: a folder holding only these (and exports) is a run's
RUN_ENTRIES = frozenset(entry.name for entry in vars(RunDir).values() if isinstance(entry, _Entry))
RUNNING, COMPLETE, INTERRUPTED, FAILED = "running", "complete", "interrupted", "failed"


class RunDirError(FgslamError, ValueError):
    """An output folder that must not be written (the message names it and says what to do)."""


class RunFailed(RuntimeError):
    """A run that failed part-way; what it had finished is in `run_dir`, the error in its run_info.json
    and the traceback in its run.log. `__cause__` is the error itself."""

    def __init__(self, run_dir: Path, where: str, error: BaseException):
        super().__init__(f"failed during {where}: {one_line(error)} (what was finished is in {run_dir}, "
                         f"the traceback in {RunDir(run_dir).log})")
        self.run_dir, self.where = run_dir, where


def _ours(name: str) -> bool:
    """Written by a run: a known entry, an export, or a temporary file of an atomic write (`.NAME.*`)."""
    return name in RUN_ENTRIES or name.startswith(RunDir.EXPORT_PREFIX) or name.startswith(".")


def _listing(names: list[str], limit: int = 4) -> str:
    shown = ", ".join(sorted(names)[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def read_status(run_dir: Path) -> dict:
    """The folder's `run_info.json` (status, stage, error ...); {} when it has none or it is unreadable."""
    try:
        return RunDir(run_dir).read_run_info()
    except (OSError, ValueError):
        return {}


def claim_run_dir(out: str | Path, data_path: str | Path | None, overwrite: bool = False) -> Path:
    """`out`, checked and made ready for a new run (see the module docstring); raises RunDirError."""
    out = Path(out).expanduser().resolve()
    if data_path:
        data = Path(data_path).expanduser().resolve()
        if out == data or (data.is_dir() and _inside(out, data)):
            raise RunDirError(f"--out {out} is inside the dataset folder {data}: choose an output folder outside it")
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {out} is a file, not a folder")
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    foreign = [name for name in entries if not _ours(name)]
    if foreign:
        raise RunDirError(f"--out {out} holds files that fgslam run did not write ({_listing(foreign)}): "
                          "choose a new or empty folder")
    if [name for name in entries if not name.startswith(".")]:
        info = read_status(out)
        empty = info.get("status") in (FAILED, INTERRUPTED) and info.get("frames_processed") == 0
        if not (overwrite or empty):        # a run that stopped before its first frame holds nothing to keep
            status = info.get("status", "unknown")
            raise RunDirError(f"--out {out} holds another run (status {status}): --overwrite replaces it whole, "
                              "or choose another --out")
        for name in entries:
            target = out / name
            shutil.rmtree(target) if target.is_dir() and not target.is_symlink() else target.unlink()
    out.mkdir(parents=True, exist_ok=True)
    RunDir(out).write_run_info({"status": RUNNING, "stage": "start-up", "pid": os.getpid(),
                                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    return out


def unique_dir(path: Path) -> Path:
    """`path`, or `path-2`, `path-3` ... the first that does not exist (default run folders named by the
    second they started in)."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}-{n}")
    return candidate


def new_folder(out: str | Path, command: str) -> Path:
    """`out` as a new or empty folder for `command` to fill; raises RunDirError naming what is there."""
    out = Path(out).expanduser()
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{command}: --out {out} is a file, not a folder")
    entries = sorted(p.name for p in out.iterdir()) if out.is_dir() else []
    if entries:
        raise RunDirError(f"{command}: --out {out} is not empty (holds {_listing(entries)}): "
                          "it writes into a new or empty folder only")
    out.mkdir(parents=True, exist_ok=True)
    return out

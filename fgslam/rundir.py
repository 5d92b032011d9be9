"""Output folders: one run per folder, never mixed with another run, never written into data.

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

from fgslam.errors import FgslamError
from fgslam.runio import write_json

# every entry a run (or `fgslam eval` / `export` / `refine` after it, `fgslam batch` around it) writes into its folder
RUN_ENTRIES = frozenset({
    "config.yaml", "run_info.json", "run.log", "trajectory.txt", "keyframes.txt", "gaussians.ply",
    "gaussians.anchor.npy", "map_state.npz", "mesh.ply", "proxy_depth", "renders", "recording.rrd",
    "mono_priors", "metrics.json", "report.md", "trajectory.png", "batch.json", "batch_traceback.txt",
    "refined", "refine.json"})
EXPORT_PREFIX = "export-"
RUNNING, COMPLETE, INTERRUPTED, FAILED = "running", "complete", "interrupted", "failed"


class RunDirError(FgslamError, ValueError):
    """An output folder that must not be written (the message names it and says what to do)."""


class RunFailed(RuntimeError):
    """A run that failed part-way; what it had finished is in `run_dir`, the error in its run_info.json
    and the traceback in its run.log. `__cause__` is the error itself."""

    def __init__(self, run_dir: Path, where: str, error: BaseException):
        super().__init__(f"failed during {where}: {one_line(error)} (what was finished is in {run_dir}, "
                         f"the traceback in {run_dir / 'run.log'})")
        self.run_dir, self.where = run_dir, where


def one_line(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _ours(name: str) -> bool:
    """Written by a run: a known entry, an export, or a temporary file of an atomic write (`.NAME.*`)."""
    return name in RUN_ENTRIES or name.startswith(EXPORT_PREFIX) or name.startswith(".")


def _listing(names: list[str], limit: int = 4) -> str:
    shown = ", ".join(sorted(names)[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def read_status(run_dir: Path) -> dict:
    """The folder's `run_info.json` (status, stage, error ...); {} when it has none or it is unreadable."""
    try:
        return json.loads((Path(run_dir) / "run_info.json").read_text())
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
    write_json(out / "run_info.json", {"status": RUNNING, "stage": "start-up", "pid": os.getpid(),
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

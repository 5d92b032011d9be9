"""`fgslam view RUN`: the run's recording.rrd in rerun's desktop viewer.

The viewer is the binary inside the rerun-sdk wheel, started through this interpreter (`python -m
rerun_cli`, what the `rerun` console script runs), so `.venv/bin/fgslam view` finds it whether or not the
venv is activated, that is whether or not `rerun` is on PATH.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from fgslam.rundir import RunDir, RunDirError


def viewer_command(recording: Path) -> list[str]:
    return [sys.executable, "-m", "rerun_cli", str(recording)]


def has_display() -> bool:
    """A desktop to open a window on: macOS and Windows always, elsewhere an X11 or Wayland session."""
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view_recording(run_dir: Path) -> None:
    """Open the run's recording in the rerun viewer, or say how to look at the run from here."""
    if not Path(run_dir).is_dir():
        raise RunDirError(f"{run_dir}: no such run directory")
    recording = RunDir(run_dir).recording
    if not recording.exists():
        raise RunDirError(f"{recording}: no recording (was the run made with viz.rerun=off?); "
                                f"`fgslam view {run_dir} --web` shows the run without one")
    if has_display():
        subprocess.run(viewer_command(recording), check=False)
    else:
        print(f"no display here: `fgslam view {run_dir} --web` serves the run to a browser, or on a machine "
              f"with a display:\n  rerun {recording.resolve()}")

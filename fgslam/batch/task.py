"""The work of one Ray task, in the worker process: one `fgslam run`, or rendering one synthetic scene.

Nothing here imports Ray: a task is a plain function, so it can be tested and rerun by hand. A run's
outcome goes into its `batch.json` before the task returns, so the run directory tells its own story
even when the driver is gone.
"""
from __future__ import annotations

import shutil
import time
import traceback

from fgslam.arguments import run_from_cli, synth_from_cli
from fgslam.batch.spec import Run, Scene, parse_cli
from fgslam.batch.state import SCENE_RECORD, write_record
from fgslam.console import QUIET, configure_console
from fgslam.rundir import RunDir
from fgslam.runtime.files import write_json


def execute(run: Run, *scenes) -> dict:
    """`fgslam <run.argv>` into a fresh `run.folder`; returns its record. A failure is recorded, not raised
    (its traceback goes to the folder's batch_traceback.txt); an interruption is recorded and re-raised.
    `scenes`: the scene tasks this run waits for (Ray resolves them before calling)."""
    configure_console(QUIET)
    shutil.rmtree(run.folder, ignore_errors=True)       # a rerun starts clean: no stale files of an older config
    run.folder.mkdir(parents=True)
    write_record(run, "running")
    since = time.perf_counter()
    try:
        run_from_cli(parse_cli(list(run.argv)))
    except (KeyboardInterrupt, SystemExit) as exc:
        interrupted = isinstance(exc, KeyboardInterrupt) or exc.code == 130
        if interrupted:
            write_record(run, "interrupted", None, time.perf_counter() - since)
            raise
        return write_record(run, "failed", f"{run.entry}: {exc}", time.perf_counter() - since)
    except Exception as exc:
        RunDir(run.folder).batch_traceback.write_text(traceback.format_exc())
        return write_record(run, "failed", f"{run.entry}: {type(exc).__name__}: {exc}", time.perf_counter() - since)
    return write_record(run, "ok", None, time.perf_counter() - since)


def render_scene(scene: Scene) -> str:
    """`fgslam synth --out scene.folder <scene.flags>`; returns the folder."""

    configure_console(QUIET)
    shutil.rmtree(scene.folder, ignore_errors=True)
    synth_from_cli(parse_cli(["synth", "--out", str(scene.folder), *scene.flags, "-q"]))
    write_json(scene.folder / SCENE_RECORD, {"flags": list(scene.flags)})
    return str(scene.folder)

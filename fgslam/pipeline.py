"""The whole system: tracking -> backend -> fusion -> mapping -> exports -> evaluation.

`run(cfg)` streams the dataset through the tracker; every keyframe, once the keyframes its fusion
neighbours need exist, gets a confidence-weighted proxy depth and goes to the mapper. Whenever the
frontend window or the backend (loop closure, global BA) moves a mapped keyframe, the mapper
deforms the Gaussians anchored to it. At the end: final global BA, non-keyframe poses, final
colour refinement, exports, evaluation; with `pipeline.refine`, the map refined at the camera's resolution into
RUN/refined (fgslam/refine.py). Every file in the run directory is written atomically.
"""
from __future__ import annotations

import random
import time
from pathlib import Path

import numpy as np
import torch

from fgslam import package_version
from fgslam.config import CONFIG_DIR, absolute_paths, load_config
from fgslam.console import LOG, progress_enabled, result, run_log
from fgslam.errors import one_line
from fgslam.eval.run import evaluate_run_dir
from fgslam.live.realtime import dataset_frames
from fgslam.rundir import FAILED, INTERRUPTED, RunDir, RunFailed, claim_run_dir, unique_dir
from fgslam.rundir.report import metrics_table, summary_line
from fgslam.runtime.stop import EXIT_INTERRUPTED, STOP, Interrupted
from fgslam.settings import settings_from
from fgslam.settings.sections import PipelineSettings, check_config
from fgslam.tracking.self_calibration import calibrated_dataset


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def default_run_dir(dataset_name: str) -> Path:
    return unique_dir(Path("runs") / f"{dataset_name}-{time.strftime('%Y%m%d-%H%M%S')}")


def resolve_config(cfg: dict, tracking_only: bool = False) -> dict:
    """`cfg` as the run directory's `config.yaml` records it (in place): paths absolute, mapping off for
    `tracking_only`. `fgslam batch` compares a finished run's config.yaml with this to decide whether to skip it."""
    absolute_paths(cfg)
    if tracking_only:
        cfg["mapping"]["enabled"] = False
    return cfg


def run(cfg: dict, tracking_only: bool = False, progress: bool = True, overwrite: bool = False,
        plugins=(), clock=None) -> Path:
    """Run the configured pipeline; returns the run directory (see DESIGN "CLI and outputs").

    `plugins`: graph plug-ins besides the config's `graph.plugins`, as names (`sparse_depth`,
    `package.module:factory`) or factories (callables taking a `fgslam.plugins.RunView` and returning a
    `fgslam.plugins.GraphPlugin`): their factors join every problem the run solves (README "Extending
    the graph").

    `pipeline.realtime`: the frames play at their timestamps' pace on `clock` (a `fgslam.live.realtime.Clock`, default
    the wall clock) and those tracking falls behind are dropped (run_info.json `frames_dropped`, `dropped_frames`).

    `cfg["out"]` must be new or empty, or hold an earlier run that `overwrite` replaces (fgslam/rundir/__init__.py).
    SIGINT or SIGTERM (fgslam/runtime/stop.py) stops the run between two steps; what is finished is written, marked
    interrupted in run_info.json, and SystemExit(130) is raised. An exception in any stage writes what is
    finished too, with the error, and raises `RunFailed` from it."""
    from fgslam.session import Session  # here, not above: `seed_everything` alone need not load the session

    check_config(cfg, plugins)          # a config built or edited in Python: its bad values fail before the folder
    progress = progress_enabled(progress)
    seed_everything(cfg["seed"])
    resolve_config(cfg, tracking_only)
    with STOP.catching():
        STOP.at("opening the dataset")
        dataset, intrinsics = calibrated_dataset(cfg, progress=progress)
        STOP.check()
        run_dir = claim_run_dir(cfg["out"] or default_run_dir(dataset.name), cfg["data"]["path"], overwrite)
        cfg["out"] = str(run_dir)
        RunDir(run_dir).write_config(cfg)
        with run_log(run_dir):
            LOG.info("fgslam %s: %s, %d frames -> %s", package_version(), dataset.name, len(dataset), run_dir,
                     extra={"console": False})
            session = None
            try:
                STOP.at("set-up")
                session = Session(cfg, dataset, run_dir, progress=progress, plugins=plugins, intrinsics=intrinsics)
                session.process_frames(*dataset_frames(cfg, dataset, session.dropped, clock))
                LOG.info("frame loop: %d frames, %d keyframes, %d Gaussians, %.1f s", session.frames_done,
                         len(session.tracker.graph.keyframes), session.num_gaussians,
                         time.perf_counter() - session.start)
                LOG.debug("frame loop stage seconds: %s",
                          ", ".join(f"{k} {v:.1f}" for k, v in session.timer.totals().items()))
                session.finish()
                STOP.at("evaluation")
                metrics = evaluate_run_dir(run_dir, progress=progress, dataset=dataset)
            except Interrupted as stop:
                LOG.warning("interrupted (%s) during %s: writing what is finished to %s", stop.signame, stop.where,
                            run_dir)
                _write_partial(session, run_dir, {"status": INTERRUPTED, "interrupted": True, "signal": stop.signame,
                                                  "stopped_at": stop.where})
                result(f"PARTIAL run: {stop}; what was finished is in {run_dir} (`fgslam eval {run_dir}` scores it)")
                raise SystemExit(EXIT_INTERRUPTED) from None
            except Exception as error:
                where = STOP.where
                LOG.error("failed during %s: %s; writing what is finished to %s", where, one_line(error), run_dir,
                          extra={"console": False})
                _write_partial(session, run_dir, {"status": FAILED, "interrupted": False, "stopped_at": where,
                                                  "error": one_line(error)})
                raise RunFailed(run_dir, where, error) from error
            result(summary_line(run_dir, metrics))
    if settings_from(cfg["pipeline"], PipelineSettings, "pipeline").refine and RunDir(run_dir).map.is_file():
        from fgslam.refine import refine_run
        refine_run(run_dir, progress=progress)
    return run_dir


def _write_partial(session, run_dir: Path, status: dict) -> None:
    """The session's finished work (or, without one, the status alone), whatever signals come meanwhile (the
    mapping thread is stopped first: it stops at its next step only while stop requests still count)."""
    if session is not None:
        session.stop_mapping()
    with STOP.holding():
        if session is not None:
            session.write_partial(status)
        else:
            RunDir(run_dir).write_run_info({**status, "frames_processed": 0})


DEMO_FRAMES = 100


def demo(out: str | None = None, progress: bool = True, overwrite: bool = False) -> Path:
    """Generate the synthetic scene and run the full CPU pipeline on it; print the metrics."""
    from fgslam.data.synth import generate  # open3d: only the demo renders a scene

    out_dir = Path(out) if out else Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    scene = out_dir / "scene"
    if not (scene / "groundtruth.txt").exists():
        LOG.info("generating the synthetic scene in %s ...", scene)
        generate(scene, frames=DEMO_FRAMES, size=(320, 240), loop=False, seed=0, progress=progress)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}", f"out={out_dir / 'run'}"])
    run_dir = run(cfg, progress=progress, overwrite=overwrite)
    metrics = RunDir(run_dir).read_metrics()
    result(metrics_table(metrics))
    result(f"outputs: {run_dir}  (report: {RunDir(run_dir).report})")
    return run_dir

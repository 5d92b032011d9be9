"""The whole system: tracking -> backend -> fusion -> mapping -> exports -> evaluation.

`run(cfg)` streams the dataset through the tracker; every keyframe, once the keyframes its fusion
neighbours need exist, gets a confidence-weighted proxy depth and goes to the mapper. Whenever the
frontend window or the backend (loop closure, global BA) moves a mapped keyframe, the mapper
deforms the Gaussians anchored to it. At the end: final global BA, non-keyframe poses, final
colour refinement, exports, evaluation. Every file in the run directory is written atomically.
"""
from __future__ import annotations

import json
import random
import signal
import threading
import time
from pathlib import Path

import numpy as np
import torch

from fgslam import package_version
from fgslam.config import CONFIG_DIR, absolute_paths, dump, load_config
from fgslam.console import LOG, progress_enabled, result, run_log
from fgslam.data import dataset_from_config
from fgslam.evaluate import evaluate_run_dir
from fgslam.report import metrics_table, summary_line
from fgslam.runio import write_text


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def default_run_dir(dataset_name: str) -> Path:
    return Path("runs") / f"{dataset_name}-{time.strftime('%Y%m%d-%H%M%S')}"


def resolve_config(cfg: dict, tracking_only: bool = False) -> dict:
    """`cfg` as the run directory's `config.yaml` records it (in place): paths absolute, mapping off for
    `tracking_only`. `fgslam batch` compares a finished run's config.yaml with this to decide whether to skip it."""
    absolute_paths(cfg)
    if tracking_only:
        cfg["mapping"]["enabled"] = False
    return cfg


def run(cfg: dict, tracking_only: bool = False, progress: bool = True) -> Path:
    """Run the configured pipeline; returns the run directory (see DESIGN "CLI and outputs")."""
    from fgslam.session import Session  # here, not above: `seed_everything` alone need not load the session

    progress = progress_enabled(progress)
    seed_everything(cfg["seed"])
    resolve_config(cfg, tracking_only)
    dataset = dataset_from_config(cfg, progress)
    if not cfg["out"]:
        cfg["out"] = str(default_run_dir(dataset.name).resolve())
    run_dir = Path(cfg["out"])
    run_dir.mkdir(parents=True, exist_ok=True)
    write_text(run_dir / "config.yaml", dump(cfg))
    with run_log(run_dir):
        LOG.info("fgslam %s: %s, %d frames -> %s", package_version(), dataset.name, len(dataset), run_dir,
                 extra={"console": False})
        session = Session(cfg, dataset, run_dir, progress=progress)
        interrupted = False
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, _interrupt)
        try:
            session.process_frames()
        except KeyboardInterrupt:
            interrupted = True
            LOG.warning("interrupted: writing the partial run (frames so far) to %s", run_dir)
        LOG.info("frame loop: %d frames, %d keyframes, %d Gaussians, %.1f s", session.frames_done,
                 len(session.tracker.graph.keyframes), session._num_gaussians(), time.perf_counter() - session.start)
        LOG.debug("frame loop stage seconds: %s", ", ".join(f"{k} {v:.1f}" for k, v in session.timings.items()))
        session.finish(interrupted=interrupted)
        metrics = evaluate_run_dir(run_dir, progress=progress, dataset=dataset)
        result(summary_line(run_dir, metrics, interrupted))
    if interrupted:
        raise SystemExit(130)
    return run_dir


def _interrupt(signum, frame):
    """SIGTERM (a job scheduler's stop) ends a run like Ctrl-C: with a valid partial run directory."""
    raise KeyboardInterrupt


DEMO_FRAMES = 100


def demo(out: str | None = None, progress: bool = True) -> Path:
    """Generate the synthetic scene and run the full CPU pipeline on it; print the metrics."""
    from fgslam.synth import generate  # open3d: only the demo renders a scene

    out_dir = Path(out) if out else Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    scene = out_dir / "scene"
    if not (scene / "groundtruth.txt").exists():
        LOG.info("generating the synthetic scene in %s ...", scene)
        generate(scene, frames=DEMO_FRAMES, size=(320, 240), loop=False, seed=0, progress=progress)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}", f"out={out_dir / 'run'}"])
    run_dir = run(cfg, progress=progress)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    result(metrics_table(metrics))
    result(f"outputs: {run_dir}  (report: {run_dir / 'report.md'})")
    return run_dir

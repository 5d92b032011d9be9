"""The whole system: tracking -> backend -> fusion -> mapping -> exports -> evaluation.

`run(cfg)` streams the dataset through the tracker; every keyframe, once the keyframes its fusion
neighbours need exist, gets a confidence-weighted proxy depth and goes to the mapper. Whenever the
frontend window or the backend (loop closure, global BA) moves a mapped keyframe, the mapper
deforms the Gaussians anchored to it. At the end: final global BA, non-keyframe poses, final
colour refinement, exports, evaluation. Every file in the run directory is written atomically.
"""
from __future__ import annotations

import random
import signal
import threading
import time
from pathlib import Path

import numpy as np
import torch

from fgslam.config import CONFIG_DIR, dump, load_config
from fgslam.data import open_dataset
from fgslam.runio import write_text


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def open_configured_dataset(cfg: dict, progress: bool = False):
    """The `data:` section's dataset as the run sees it: rectified when `data.rolling_shutter` > 0 (the run
    and its evaluation both open it here, so the map is scored against the images it was fitted to)."""
    from fgslam.tracking.rolling_shutter import rectified_dataset

    d = cfg["data"]
    dataset = open_dataset(d["path"], kind=d["kind"], size=d["size"], frames=d["frames"],
                           intrinsics=d["intrinsics"], distortion=d["distortion"], depth_scale=d["depth_scale"])
    return rectified_dataset(dataset, cfg, progress)


def default_run_dir(dataset_name: str) -> Path:
    return Path("runs") / f"{dataset_name}-{time.strftime('%Y%m%d-%H%M%S')}"


def run(cfg: dict, tracking_only: bool = False, progress: bool = True) -> Path:
    """Run the configured pipeline; returns the run directory (see DESIGN "CLI and outputs")."""
    from fgslam.evaluate import evaluate_run_dir
    from fgslam.session import Session

    seed_everything(cfg["seed"])
    dataset = open_configured_dataset(cfg, progress)
    if tracking_only:
        cfg["mapping"]["enabled"] = False
    run_dir = Path(cfg["out"]) if cfg["out"] else default_run_dir(dataset.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_text(run_dir / "config.yaml", dump(cfg))

    session = Session(cfg, dataset, run_dir, progress=progress)
    interrupted = False
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        session.process_frames()
    except KeyboardInterrupt:
        interrupted = True
        print(f"\ninterrupted: writing the partial run (frames so far) to {run_dir}")
    session.finish(interrupted=interrupted)
    metrics = evaluate_run_dir(run_dir, progress=progress, dataset=dataset)
    print(summary_line(run_dir, metrics, interrupted))
    if interrupted:
        raise SystemExit(130)
    return run_dir


def _interrupt(signum, frame):
    """SIGTERM (a job scheduler's stop) ends a run like Ctrl-C: with a valid partial run directory."""
    raise KeyboardInterrupt


def summary_line(run_dir: Path, metrics: dict, interrupted: bool = False) -> str:
    def fmt(key, scale=1.0, unit="", digits=2):
        value = metrics.get(key)
        return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"
    state = "PARTIAL run (interrupted)" if interrupted else "done"
    return (f"{state}: {metrics.get('num_frames')} frames, {metrics.get('num_keyframes')} keyframes, "
            f"ATE {fmt('ate_rmse_m', 100, ' cm')}, PSNR(kf) {fmt('psnr_kf', unit=' dB')}, "
            f"{metrics.get('num_gaussians') or 0} Gaussians, {fmt('runtime_s', unit=' s', digits=0)} -> {run_dir}")


def config_from_cli(args) -> dict:
    overrides = list(args.overrides)
    if args.data is not None:
        overrides.append(f"data.path={args.data}")
    if args.out is not None:
        overrides.append(f"out={args.out}")
    if args.frames is not None:
        overrides.append(f"data.frames='{args.frames}'")
    if args.device is not None:
        overrides.append(f"device={args.device}")
    cfg = load_config(args.config, overrides)
    if cfg["device"] == "cuda" and not torch.cuda.is_available():
        raise SystemExit("fgslam run: --device cuda was asked for but torch has no CUDA device")
    return cfg


def run_from_cli(args) -> Path:
    return run(config_from_cli(args), tracking_only=args.tracking_only)


DEMO_FRAMES = 100


def demo(out: str | None = None) -> Path:
    """Generate the synthetic scene and run the full CPU pipeline on it; print the metrics."""
    from fgslam.synth import generate

    out_dir = Path(out) if out else Path("runs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    scene = out_dir / "scene"
    if not (scene / "groundtruth.txt").exists():
        print(f"generating the synthetic scene in {scene} ...")
        generate(scene, frames=DEMO_FRAMES, size=(320, 240), loop=False, seed=0)
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}", f"out={out_dir / 'run'}"])
    run_dir = run(cfg)
    import json
    metrics = json.loads((run_dir / "metrics.json").read_text())
    print(metrics_table(metrics))
    print(f"outputs: {run_dir}  (report: {run_dir / 'report.md'})")
    return run_dir


def metrics_table(metrics: dict) -> str:
    rows = [("ATE RMSE (all frames)", "ate_rmse_m", 100, "cm"), ("ATE static baseline", "ate_static_m", 100, "cm"),
            ("rotation error", "are_rmse_deg", 1, "deg"),
            ("rotation error (orientation-aligned)", "are_orient_rmse_deg", 1, "deg"), ("PSNR keyframes", "psnr_kf", 1, "dB"),
            ("SSIM keyframes", "ssim_kf", 1, ""), ("PSNR held-out", "psnr_heldout", 1, "dB"),
            ("depth L1", "depth_l1_m", 100, "cm"), ("proxy depth L1", "proxy_depth_l1_m", 100, "cm"),
            ("keyframes", "num_keyframes", 1, ""), ("Gaussians", "num_gaussians", 1, ""),
            ("runtime", "runtime_s", 1, "s")]
    lines = ["| metric | value |", "| --- | --- |"]
    for label, key, scale, unit in rows:
        value = metrics.get(key)
        text = "null" if value is None else (f"{value * scale:.3f} {unit}".strip() if isinstance(value, float)
                                             else f"{value} {unit}".strip())
        lines.append(f"| {label} | {text} |")
    return "\n".join(lines)

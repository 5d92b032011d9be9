"""The `position_prior` plug-in on the synthetic room: SE(3) ATE of the tracking-only trajectory without the
plug-in, with it, and the error of the fixes themselves (as they are, and after their own SE(3) alignment).
The fixes are GT positions at `--rate` Hz plus Gaussian noise of `--sigma` m per axis.

    .venv/bin/python -m bench.position_prior --out DIR [--frames 120] [--sigma 0.05] [--rate 1] [--seed 0]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fgslam.config import CONFIG_DIR, load_config
from fgslam.data import dataset_from_config
from fgslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from fgslam.eval.trajectory import ate
from fgslam.session import stream


def write_fixes(groundtruth: Path, out: Path, sigma: float, rate: float, seed: int) -> Path:
    """GT positions every 1/`rate` s (the GT pose nearest each time), each axis plus N(0, sigma^2)."""
    times, poses = read_tum_trajectory(groundtruth)
    picks = sorted({int(np.argmin(np.abs(times - t))) for t in np.arange(times[0], times[-1] + 1e-9, 1.0 / rate)})
    fixes = poses[picks].copy()
    fixes[:, :3, 3] += np.random.default_rng(seed).normal(0.0, sigma, (len(picks), 3))
    return write_tum_trajectory(out, times[picks], fixes)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--sigma", type=float, default=0.05)
    parser.add_argument("--rate", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from fgslam.data.synth import generate
    scene = args.out / "scene"
    if not (scene / "groundtruth.txt").exists():
        generate(scene, frames=args.frames, seed=0)
    fixes = write_fixes(scene / "groundtruth.txt", args.out / "fixes.txt", args.sigma, args.rate, args.seed)
    gt = str(scene / "groundtruth.txt")
    rows = {f"fixes ({align})": ate(str(fixes), gt, align=align)["ate_rmse_m"] for align in ("none", "se3")}
    for name, plugins in (("without", []), ("with position_prior", ["position_prior"])):
        cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}", "mapping.enabled=false",
                                                           f"graph.position_prior.file={fixes}",
                                                           f"graph.position_prior.sigma={args.sigma}"])
        result = stream(cfg, dataset_from_config(cfg), plugins=plugins).result
        rows[name] = ate((result.timestamps, result.poses), gt, align="se3")["ate_rmse_m"]
    print(f"synthetic room, {args.frames} frames, fixes at {args.rate:g} Hz with sigma {100 * args.sigma:g} cm")
    print("| trajectory | SE(3) ATE (cm) |\n|---|---|")
    for name, value in rows.items():
        print(f"| {name} | {100 * value:.2f} |")
    if args.json:
        print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()

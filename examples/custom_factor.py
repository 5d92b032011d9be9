"""A factor of your own in the SLAM problem: the camera's height above a known ground plane is constant.

    python examples/custom_factor.py [--frames 60] [--size 320x240] [--sigma 0.001]

A camera on a robot stays at one height. Here it drives the synthetic corridor (`fgslam synth --path
corridor`, without the walker's bob). That is one `gtsam.CustomFactor` per keyframe, `r = n . t_i / sigma`:
no height change along the ground normal n since keyframe 0, the world's origin (a monocular run has no
metric scale, so no absolute height). A graph plug-in puts it in every problem the run solves; the
script runs the corridor without and with it and prints how far the keyframes stray from keyframe 0's
height and the trajectory error.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gtsam
import numpy as np

from fgslam.config import CONFIG_DIR, load_config
from fgslam.data import dataset_from_config
from fgslam.data.synth import write_sequence
from fgslam.data.synth_forward import build_forward_scene, forward_path
from fgslam.eval.trajectory import align_trajectories
from fgslam.plugins import GraphPlugin
from fgslam.session import stream


def height_factor(key: int, normal: np.ndarray, sigma: float) -> gtsam.CustomFactor:
    """`n . t / sigma` of the pose at `key`; d t = R d v under GTSAM's right perturbation of [w, v]."""
    def error(this, values, jacobians):
        pose = values.atPose3(this.keys()[0])
        if jacobians is not None:
            jacobians[0] = np.concatenate([np.zeros(3), normal @ pose.rotation().matrix()])[None] / sigma
        return np.array([normal @ pose.translation() / sigma])
    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(1), [key], error)


class ConstantHeight(GraphPlugin):
    """The ground normal in keyframe 0's camera frame (the run's world) from the dataset's first GT pose."""

    def __init__(self, run, sigma: float):
        self.normal = run.dataset.gt_poses()[0][:3, :3].T @ np.array([0.0, 0.0, 1.0])
        self.sigma = sigma

    def pose_factors(self, run, keyframes):
        return [height_factor(run.keyframe(i).pose_key, self.normal, self.sigma) for i in keyframes if i > 0]


def height_spread(session) -> tuple[float, float]:
    """(RMS keyframe height change from keyframe 0, ATE RMSE), metres after Sim(3) alignment to GT."""
    result, gt = session.result, session.dataset.gt_poses()
    aligned = align_trajectories((result.timestamps, result.poses), (session.dataset.timestamps, gt))
    heights = aligned.est_poses[result.keyframe_indices, 2, 3] - gt[0, 2, 3]
    errors = aligned.est_poses[:, :3, 3] - aligned.gt_poses[:, :3, 3]
    return float(np.sqrt(np.mean(heights ** 2))), float(np.sqrt(np.mean(np.sum(errors ** 2, axis=1))))


def main(argv=None) -> dict[str, tuple[float, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--size", default="320x240")
    parser.add_argument("--sigma", type=float, default=0.001, help="of the height change, in the run's units")
    args = parser.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as folder:
        poses = forward_path("corridor", args.frames, speed=0.1)
        poses[:, 2, 3] = poses[0, 2, 3]                                   # world z is up: one height
        scene = write_sequence(Path(folder) / "corridor", build_forward_scene("corridor", 0, 0.1 * args.frames),
                               poses, size)
        cfg = load_config(CONFIG_DIR / "forward.yaml", [f"data.path={scene}", "mapping.enabled=false"])
        found = {}
        for name, plugins in (("without", []), ("with", [lambda run: ConstantHeight(run, args.sigma)])):
            session = stream(cfg, dataset_from_config(cfg), plugins=plugins)
            found[name] = height_spread(session)
            print(f"{name:>7} the height factor: keyframe height change {100 * found[name][0]:.2f} cm RMS, "
                  f"ATE {100 * found[name][1]:.2f} cm")
    return found


if __name__ == "__main__":
    main()

"""Every frame's pose from one small factor graph, once the keyframes are final.

Each non-keyframe is measured on its own (motion-only refinement on its flow from its reference keyframe,
`motion_only.refine_pose`) and each keyframe by its window and bundle adjustments: their errors are
independent from frame to frame, so consecutive poses jitter about the path (on TUM fr1/rpy the keyframes
alone, with the frames between them interpolated, jitter 5.8x as much as GT). Here every pose becomes a
Gaussian prior, consecutive frames are tied by a constant-velocity prior (`factors.motion`), and one
Gauss-Newton solve over all frames gives the poses. The graph's keyframe poses (`keyframes.txt`, the map's)
are not changed: the smoothed trajectory is the per-frame output.

The two noise levels come from the run's own poses, without GT (`moment_noise`): per-frame measurement
noise adds the same variance to the poses' second differences at every stride, a smooth motion a variance
that grows with the stride, so second differences over a few strides separate them. One isotropic level per
group (rotation, translation) for every frame: on TUM fr1/rpy frames 0-199, shaping the non-keyframes'
priors by their refinement's Gauss-Newton information instead gave more jitter (1.89x GT against 1.70x,
measured with a one-stride noise estimate) at the same ATE.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np
from scipy.optimize import nnls

from factors.motion import constant_velocity_factor, velocity_change

LOG = logging.getLogger("fgslam")

# Second differences over strides 1..STRIDES frames separate the two noise levels: the measurement noise
# adds the same variance at every stride, the motion's accelerations a variance growing as stride^3. A few
# frames is the scale the smoother acts on (about 0.2 s at 30 Hz).
STRIDES = 6
# Variance floor, as a fraction of the one-frame second differences' mean square: keeps the graph well posed
# when a fit finds no measurement noise or no motion.
_VARIANCE_FLOOR = 1e-6
_ABSOLUTE_FLOOR = 1e-18     # ... and a floor of its own when those are zero (a camera that does not move)


@dataclass(frozen=True)
class MotionNoise:
    """Per-axis variances by group, [rotation, translation]: of one frame's measured pose (rad^2, units^2,
    tangent `[omega, v]` of a right perturbation) and of the velocity change between two consecutive frame
    intervals (`factors.motion.velocity_change`: (rad/s)^2, (units/s)^2)."""

    measurement: np.ndarray
    acceleration: np.ndarray


def velocity_changes(timestamps: np.ndarray, poses: np.ndarray, stride: int = 1) -> np.ndarray:
    """(N - 2 stride, 6) `velocity_change` of the poses i - stride, i, i + stride for every i."""
    pose3 = [gtsam.Pose3(p) for p in poses]
    return np.array([velocity_change((pose3[i - stride], pose3[i], pose3[i + stride]),
                                     timestamps[i] - timestamps[i - stride], timestamps[i + stride] - timestamps[i])
                     for i in range(stride, len(poses) - stride)]).reshape(-1, 6)


def moment_noise(timestamps: np.ndarray, poses: np.ndarray) -> MotionNoise:
    """Measurement and acceleration variances of `poses`, per group, from their second differences.

    Model: pose_i = truth_i (+) n_i, n white with variance s^2 per axis, and the truth a white-noise-
    acceleration motion of spectral density Qc. The second difference over `k` frames of interval dt,
    x_(i+k) - 2 x_i + x_(i-k) (`velocity_change` times k dt), then has variance 6 s^2 + (2/3) Qc (k dt)^3
    per axis; a weighted non-negative least-squares fit over k = 1..STRIDES gives s^2 and Qc. The
    acceleration variance returned is what the truth gives the one-frame `velocity_change`: (2/3) Qc dt.
    """
    if len(poses) < 3:
        raise ValueError(f"moment_noise: needs at least 3 poses, got {len(poses)}")
    dt = float(np.mean(np.diff(timestamps)))
    strides = np.arange(1, min(STRIDES, (len(poses) - 1) // 2) + 1)
    changes = [velocity_changes(timestamps, poses, int(k)) * (k * dt) for k in strides]
    measurement, acceleration = np.zeros(2), np.zeros(2)
    for group, axes in enumerate((slice(0, 3), slice(3, 6))):
        variances = np.array([np.mean(c[:, axes] ** 2) for c in changes])
        design = np.stack([np.full(len(strides), 6.0), (2.0 / 3.0) * (strides * dt) ** 3], axis=1)
        weight = 1.0 / np.maximum(variances, 1e-300)          # the spread of a variance estimate grows with it
        (white, density), _ = nnls(design * weight[:, None], variances * weight)
        floor = max(_VARIANCE_FLOOR * variances[0], _ABSOLUTE_FLOOR)   # poses that move exactly linearly
        measurement[group] = max(white, floor)
        acceleration[group] = max((2.0 / 3.0) * density * dt, floor / dt**2)
    return MotionNoise(measurement, acceleration)


def smooth_poses(timestamps: np.ndarray, poses: np.ndarray, measured: np.ndarray, noise: MotionNoise) -> np.ndarray:
    """Poses (N, 4, 4) minimising the measurement priors plus the constant-velocity priors.

    `poses`: every frame's measured pose; `measured[i]` False: frame i has none (an untrackable frame, whose
    pose is only a guess), so it follows the motion prior alone.
    """
    n = len(poses)
    if n < 3:
        return poses.copy()
    dt = np.diff(timestamps)
    if not np.all(dt > 0):
        raise ValueError("smooth_poses: timestamps must be strictly increasing")
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    prior = gtsam.noiseModel.Diagonal.Variances(np.repeat(noise.measurement, 3))
    for i in range(n):
        values.insert(i, gtsam.Pose3(poses[i]))
        if measured[i]:
            graph.add(gtsam.PriorFactorPose3(i, gtsam.Pose3(poses[i]), prior))
    mean_dt = float(np.mean(dt))
    for i in range(n - 2):
        stretch = 0.5 * (dt[i] + dt[i + 1]) / mean_dt        # velocity random walk: variance grows with time
        model = gtsam.noiseModel.Diagonal.Variances(np.repeat(noise.acceleration, 3) * stretch)
        graph.add(constant_velocity_factor((i, i + 1, i + 2), dt[i], dt[i + 1], model))
    try:
        result = gtsam.GaussNewtonOptimizer(graph, values).optimize()
    except RuntimeError as error:         # an ill-conditioned system: keep the measured poses as they are
        LOG.warning("per-frame smoothing skipped (%s): trajectory.txt holds the measured poses",
                    str(error).split(".")[0])
        return poses.copy()
    return np.stack([result.atPose3(i).matrix() for i in range(n)])

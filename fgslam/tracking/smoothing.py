"""Every frame's pose from one small factor graph, once the keyframes they hang from are final.

Each non-keyframe is measured on its own (motion-only refinement on its flow from its reference keyframe,
`motion_only.refine_pose`): its errors are independent from frame to frame, so consecutive poses jitter
about the path. Here the per-frame measurements become Gaussian priors (the refinement's own Gauss-Newton
information: the shape of what the flow determines, rotation and translation coupled as the view couples
them), consecutive frames are tied by a constant-velocity prior (`factors.motion`), keyframes are held, and
one Gauss-Newton solve over all frames gives the poses.

The two noise levels come from the run's own poses, without GT (`moment_noise`): white per-frame noise of
variance s^2 makes the second differences of the poses correlate with their neighbours by -4 s^2, which a
smooth motion does not, so the lag-0 and lag-1 moments of the second differences separate the measurement
noise from the motion's own acceleration.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors.motion import constant_velocity_factor, velocity_change

# Variance floors, as fractions of the second differences' mean square: a run whose second differences
# carry no noise evidence (lag-1 correlation >= 0) or nothing else keeps a well-posed graph.
_VARIANCE_FLOOR = 1e-6


@dataclass(frozen=True)
class MotionNoise:
    """Per-group variances, [rotation, translation]: of one frame's measurement (rad^2, units^2; the mean over
    frames of what the flow information scales to) and of the change of body-frame velocity between two
    consecutive intervals ((rad/s)^2, (units/s)^2)."""

    measurement: np.ndarray
    acceleration: np.ndarray


def velocity_changes(timestamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(N-2, 6) `velocity_change` of every three consecutive poses."""
    pose3 = [gtsam.Pose3(p) for p in poses]
    dt = np.diff(timestamps)
    return np.array([velocity_change((pose3[i], pose3[i + 1], pose3[i + 2]), dt[i], dt[i + 1])
                     for i in range(len(poses) - 2)]).reshape(-1, 6)


def moment_noise(timestamps: np.ndarray, poses: np.ndarray) -> MotionNoise:
    """Measurement and acceleration variances of `poses` under the model the smoother assumes.

    Model: pose_i = truth_i (+) n_i, n white with variance s^2 per axis; the truth's twist changes `a` white
    with variance q. With frame interval dt the measured twist changes then have, per axis,
    mean(a_i^2) = q + 6 s^2 / dt^2 and mean(a_i a_(i+1)) = -4 s^2 / dt^2 (the second-difference stencil
    1, -2, 1 against itself shifted by one). Rotation and translation axes are pooled in two groups.
    """
    changes = velocity_changes(timestamps, poses)
    dt = float(np.mean(np.diff(timestamps)))
    measurement, acceleration = np.zeros(2), np.zeros(2)
    for group, axes in enumerate((slice(0, 3), slice(3, 6))):
        a = changes[:, axes]
        lag0 = float(np.mean(a**2))
        lag1 = float(np.mean(a[1:] * a[:-1])) if len(a) > 1 else 0.0
        white = max(-lag1 / 4.0, _VARIANCE_FLOOR * lag0)          # s^2 / dt^2
        measurement[group] = white * dt**2
        acceleration[group] = max(lag0 - 6.0 * white, _VARIANCE_FLOOR * lag0)
    return MotionNoise(measurement, acceleration)


def smooth_poses(timestamps: np.ndarray, poses: np.ndarray, held: np.ndarray, information: list,
                 noise: MotionNoise) -> np.ndarray:
    """Poses (N, 4, 4) minimising measurement priors plus constant-velocity priors, `held` frames fixed.

    `poses`: every frame's measured pose (held frames: their final keyframe pose); `information[i]`: the (6, 6)
    flow information of frame i's measurement, up to a common scale, or None (untrackable frame, held frame:
    no prior). The common scale is set so that the measurements' mean variance per translation axis is
    `noise.measurement[1]` (the translation is what the flow's scale ambiguity shakes most); frames without
    a measurement follow the motion prior alone.
    """
    n = len(poses)
    if n < 3:
        return poses.copy()
    dt = np.diff(timestamps)
    if not np.all(dt > 0):
        raise ValueError("smooth_poses: timestamps must be strictly increasing")
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for i in range(n):
        values.insert(i, gtsam.Pose3(poses[i]))
        if held[i]:
            graph.add(gtsam.NonlinearEqualityPose3(i, gtsam.Pose3(poses[i])))
    scale = _information_scale(information, held, noise.measurement[1])
    for i in np.flatnonzero(~held):
        if information[i] is not None:
            model = gtsam.noiseModel.Gaussian.Information(scale * information[i])
            graph.add(gtsam.PriorFactorPose3(int(i), gtsam.Pose3(poses[i]), model))
    mean_dt = float(np.mean(dt))
    sigma = np.sqrt(np.repeat(noise.acceleration, 3))
    for i in range(n - 2):
        stretch = np.sqrt(0.5 * (dt[i] + dt[i + 1]) / mean_dt)      # velocity random walk: variance ~ time
        graph.add(constant_velocity_factor((i, i + 1, i + 2), dt[i], dt[i + 1],
                                           gtsam.noiseModel.Diagonal.Sigmas(sigma * stretch)))
    result = gtsam.GaussNewtonOptimizer(graph, values).optimize()
    return np.stack([result.atPose3(i).matrix() for i in range(n)])


def _information_scale(information: list, held: np.ndarray, translation_variance: float) -> float:
    """Factor turning the flow informations into inverse covariances whose mean translation variance per
    axis is `translation_variance`."""
    variances = [np.trace(np.linalg.inv(info)[3:, 3:]) / 3.0
                 for info, h in zip(information, held) if info is not None and not h]
    if not variances:
        return 1.0
    return float(np.mean(variances)) / translation_variance

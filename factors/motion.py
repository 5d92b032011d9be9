"""A constant-velocity motion prior on three consecutive camera poses.

The residual is the change of velocity from one interval to the next, the motion's acceleration: zero for a
camera that keeps moving as it moved, whatever its speed, so it smooths measured poses without pulling them
towards standing still (a zero-velocity prior, `BetweenFactor(identity)`, shrinks every motion). Rotation and
translation are separate: the body-frame angular velocity `Log(R_a^T R_b) / dt` and the world-frame velocity
`(t_b - t_a) / dt`. A body-frame SE(3) twist would tie the translation's direction to the rotation, so a
confident translation prior would bend the orientations to keep the body-frame velocity constant.
"""
from __future__ import annotations

import gtsam
import numpy as np


def velocity_change(poses: tuple[gtsam.Pose3, gtsam.Pose3, gtsam.Pose3], dt_a: float, dt_b: float,
                    jacobians: list | None = None) -> np.ndarray:
    """`[Log(R1^T R2) / dt_b - Log(R0^T R1) / dt_a, (t2 - t1) / dt_b - (t1 - t0) / dt_a]`, with its
    Jacobians with respect to the three poses (GTSAM's right perturbation, tangent `[omega, v]`) written
    into `jacobians` if given."""
    rotations = [p.rotation() for p in poses]
    log_a, log_b = np.zeros((3, 3), order="F"), np.zeros((3, 3), order="F")
    relative_a, relative_b = rotations[0].between(rotations[1]), rotations[1].between(rotations[2])
    omega_a = gtsam.Rot3.Logmap(relative_a, log_a)
    omega_b = gtsam.Rot3.Logmap(relative_b, log_b)
    t0, t1, t2 = (p.translation() for p in poses)
    if jacobians is not None:
        rot = [np.zeros((6, 6)) for _ in range(3)]
        # d(R_a^T R_b) / d R_a = -(R_a^T R_b)^T, / d R_b = I (right perturbations)
        rot[0][:3, :3] = (log_a @ relative_a.matrix().T) / dt_a
        rot[1][:3, :3] = -(log_b @ relative_b.matrix().T) / dt_b - log_a / dt_a
        rot[2][:3, :3] = log_b / dt_b
        # t(T Exp([w, v])) = t + R v to first order
        for k, coefficient in enumerate((1.0 / dt_a, -1.0 / dt_a - 1.0 / dt_b, 1.0 / dt_b)):
            rot[k][3:, 3:] = coefficient * rotations[k].matrix()
        jacobians[0], jacobians[1], jacobians[2] = rot
    return np.concatenate([omega_b / dt_b - omega_a / dt_a, (t2 - t1) / dt_b - (t1 - t0) / dt_a])


def constant_velocity_factor(keys: tuple[int, int, int], dt_a: float, dt_b: float,
                             noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Factor on poses `keys` (at times t0 < t1 < t2, `dt_a = t1 - t0`, `dt_b = t2 - t1`) whose residual is
    `velocity_change`, in rad/s and translation units per second."""
    if not (dt_a > 0 and dt_b > 0):
        raise ValueError(f"constant_velocity_factor: intervals must be positive, got {dt_a}, {dt_b}")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        poses = tuple(values.atPose3(k) for k in this.keys())
        return velocity_change(poses, dt_a, dt_b, jacobians)

    return gtsam.CustomFactor(noise, list(keys), error)

"""A constant-velocity motion prior on three consecutive camera poses.

The body-frame twist between poses, `Log(T_a^-1 T_b) / dt`, is constant along a screw motion, so its change
from one interval to the next is the motion's acceleration: zero for a camera that keeps moving as it moved,
whatever its speed. Penalising it smooths measured poses without pulling them towards standing still (a
zero-velocity prior, `BetweenFactor(identity)`, shrinks every motion).
"""
from __future__ import annotations

import gtsam
import numpy as np


def twist_change(poses: tuple[gtsam.Pose3, gtsam.Pose3, gtsam.Pose3], dt_a: float, dt_b: float,
                 jacobians: list | None = None) -> np.ndarray:
    """`Log(T1^-1 T2) / dt_b - Log(T0^-1 T1) / dt_a` ([omega, v], GTSAM's tangent order), with its
    Jacobians with respect to the three poses (right perturbation) written into `jacobians` if given."""
    p0, p1, p2 = poses
    ha0, ha1, hb1, hb2 = (np.zeros((6, 6), order="F") for _ in range(4))
    log_a, log_b = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    xi_a = gtsam.Pose3.Logmap(p0.between(p1, ha0, ha1), log_a)
    xi_b = gtsam.Pose3.Logmap(p1.between(p2, hb1, hb2), log_b)
    if jacobians is not None:
        jacobians[0] = -(log_a @ ha0) / dt_a
        jacobians[1] = (log_b @ hb1) / dt_b - (log_a @ ha1) / dt_a
        jacobians[2] = (log_b @ hb2) / dt_b
    return xi_b / dt_b - xi_a / dt_a


def constant_velocity_factor(keys: tuple[int, int, int], dt_a: float, dt_b: float,
                             noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Factor on poses `keys` (at times t0 < t1 < t2, `dt_a = t1 - t0`, `dt_b = t2 - t1`) whose residual is
    `twist_change`: a change of body-frame velocity, in rad/s and translation units per second."""
    if not (dt_a > 0 and dt_b > 0):
        raise ValueError(f"constant_velocity_factor: intervals must be positive, got {dt_a}, {dt_b}")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> np.ndarray:
        poses = tuple(values.atPose3(k) for k in this.keys())
        return twist_change(poses, dt_a, dt_b, jacobians)

    return gtsam.CustomFactor(noise, list(keys), error)

"""Relative errors of an aligned trajectory: RPE (evo's) and jitter (second differences of the positions).

ATE says where the camera was; these say whether its motion between frames is right, which is what a
controller, an AR overlay or a view-synthesis trainer consumes. RPE is evo's `RPE` metric on the
Sim(3)-aligned pairs of `align_trajectories`, i.e. `evo_rpe tum GT EST --align --correct_scale --all_pairs
--delta N --delta_unit f` (the alignment's rotation and translation leave RPE unchanged; its scale is what
makes a monocular estimate's translations comparable). TUM's RPE compares poses 1 s apart; evo pairs
frames by index, so the 1 s becomes the number of frames at the sequence's mean frame interval (the mean, not the
median: GT at 100 Hz quantises the associated timestamps to 10 ms steps).
"""
from __future__ import annotations

import numpy as np
from evo.core import metrics
from evo.core.trajectory import PoseTrajectory3D

from fgslam.eval.trajectory import AlignedTrajectories

RPE_SECONDS = 1.0


def rpe_delta_frames(timestamps: np.ndarray, seconds: float = RPE_SECONDS) -> int:
    """Frames spanning `seconds` at the mean frame interval (at least 1)."""
    interval = float(timestamps[-1] - timestamps[0]) / max(len(timestamps) - 1, 1)
    return max(1, int(round(seconds / interval)))


def rpe_rmse(aligned: AlignedTrajectories, delta: int, relation: metrics.PoseRelation) -> float:
    """evo's RPE RMSE over all pairs `delta` frames apart (translation in GT units, rotation in degrees)."""
    gt = PoseTrajectory3D(poses_se3=list(aligned.gt_poses), timestamps=aligned.timestamps)
    est = PoseTrajectory3D(poses_se3=list(aligned.est_poses), timestamps=aligned.timestamps)
    rpe = metrics.RPE(relation, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=True)
    rpe.process_data((gt, est))
    return float(rpe.get_statistic(metrics.StatisticsType.rmse))


def second_difference_rms(positions: np.ndarray) -> float:
    """RMS norm of p[i+1] - 2 p[i] + p[i-1]: per-frame acceleration, which measurement noise inflates."""
    second = positions[2:] - 2.0 * positions[1:-1] + positions[:-2]
    return float(np.sqrt(np.mean(np.sum(second**2, axis=1))))


def relative_errors(aligned: AlignedTrajectories) -> tuple[dict, dict]:
    """(metrics, null reasons) for `rpe_trans_m_s`, `rpe_rot_deg_s` (pairs 1 s apart), `rpe_frame_trans_m`
    (consecutive frames) and `jitter_ratio` (the aligned estimate's `second_difference_rms` over GT's)."""
    keys = ("rpe_trans_m_s", "rpe_rot_deg_s", "rpe_frame_trans_m", "jitter_ratio")
    values: dict = dict.fromkeys(keys)
    reasons: dict[str, str] = {}
    n = len(aligned.timestamps)
    if n < 3:
        return values, dict.fromkeys(keys, f"needs at least 3 poses associated with GT, got {n}")
    delta = rpe_delta_frames(aligned.timestamps)
    if delta < n:
        values["rpe_trans_m_s"] = rpe_rmse(aligned, delta, metrics.PoseRelation.translation_part)
        values["rpe_rot_deg_s"] = rpe_rmse(aligned, delta, metrics.PoseRelation.rotation_angle_deg)
    else:
        reasons["rpe_trans_m_s"] = reasons["rpe_rot_deg_s"] = (
            f"the {n} poses span less than {RPE_SECONDS:g} s ({delta} frames)")
    values["rpe_frame_trans_m"] = rpe_rmse(aligned, 1, metrics.PoseRelation.translation_part)
    gt_jitter = second_difference_rms(aligned.gt_poses[:, :3, 3])
    if gt_jitter > 0:
        values["jitter_ratio"] = second_difference_rms(aligned.est_poses[:, :3, 3]) / gt_jitter
    else:
        reasons["jitter_ratio"] = "GT positions have no second difference (constant velocity)"
    return values, reasons

"""Absolute trajectory error (ATE) through evo, read against the motionless-camera baseline.

Association, Umeyama alignment and the error statistics are evo's own code, called in the same order as
`evo_ape tum GT EST --align [--correct_scale] --t_max_diff MAX_DIFF`, so the numbers equal evo's CLI.
What evo leaves undefined is handled here: an estimate whose positions never move (evo's Umeyama raises
"degenerate covariance rank"). Its best Sim(3)/SE(3) placement is the GT centroid, so it scores exactly
`ate_static_m`, the RMS of the GT positions about their centroid: the trivial baseline every ATE must beat.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from evo.core import metrics, sync
from evo.core.geometry import GeometryException
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from fgslam.data.errors import DatasetError
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.errors import ConfigError, FgslamError, MissingFileError
from fgslam.geometry import Sim3, nearest_rotation

ALIGN_MODES = ("sim3", "se3", "none")

TrajectoryInput = str | os.PathLike | tuple[np.ndarray, np.ndarray]
"""A TUM trajectory file, or `(timestamps (N,), poses (N, 4, 4) T_wc)`."""

# Positions whose RMS spread is below this fraction of their magnitude (floor 1 m) are a motionless camera:
# float64 round-off of composed transforms, not motion an alignment could fit.
_MOTIONLESS_RTOL = 1e-9


class AlignmentError(FgslamError, ValueError):
    """Two trajectories that give no alignment: no estimated pose near a GT one, or too few to fix one."""


@dataclass(frozen=True)
class AlignedTrajectories:
    """The associated pose pairs after alignment (for plots and per-frame errors)."""

    timestamps: np.ndarray  # (N,) of the GT poses
    est_poses: np.ndarray  # (N, 4, 4) aligned estimate
    gt_poses: np.ndarray  # (N, 4, 4)
    alignment: Sim3  # maps the estimate's world frame onto the GT's
    motionless: bool  # the estimate never moved: alignment rotation from orientations, scale 0 (sim3)


def load_trajectory(traj: TrajectoryInput, what: str = "trajectory") -> PoseTrajectory3D:
    """Read a TUM file or wrap `(timestamps, poses)`; bad input raises naming `what` and the file."""
    if isinstance(traj, (str, os.PathLike)):
        path = Path(traj)
        if not path.is_file():
            raise MissingFileError(f"{what} file not found: {path}")
        read_tum_trajectory(path)     # one-line errors naming the line: bad tokens, non-finite values, order
        try:
            return file_interface.read_tum_trajectory_file(str(path))
        except file_interface.FileInterfaceException as e:
            raise DatasetError(f"{what} file {path}: expected TUM lines 'timestamp tx ty tz qx qy qz qw' ({e})") from e
    if not (isinstance(traj, tuple) and len(traj) == 2):
        raise TypeError(f"{what}: expected a TUM file path or (timestamps, poses), got {type(traj).__name__}")
    stamps = np.asarray(traj[0], dtype=np.float64)
    poses = np.asarray(traj[1], dtype=np.float64)
    if stamps.ndim != 1 or poses.shape != (len(stamps), 4, 4) or len(stamps) == 0:
        raise ValueError(f"{what}: expected timestamps (N,) and poses (N, 4, 4) with N > 0, "
                         f"got {stamps.shape} and {poses.shape}")
    if not (np.isfinite(stamps).all() and np.isfinite(poses).all()):
        raise ValueError(f"{what}: timestamps and poses must be finite")
    return PoseTrajectory3D(poses_se3=list(poses), timestamps=stamps)


def static_baseline(gt_positions: np.ndarray) -> float:
    """ATE of a camera that never moves, optimally placed: RMS of the GT positions about their centroid."""
    centred = gt_positions - gt_positions.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))


def align_trajectories(est: TrajectoryInput, gt: TrajectoryInput, align: str = "sim3",
                       max_diff: float = 0.02) -> AlignedTrajectories:
    """Associate `est` to `gt` by timestamp (within `max_diff` s) and align it: Sim(3), SE(3) or not at all."""
    if align not in ALIGN_MODES:
        raise ConfigError(f"align (eval.align, --align): expected one of {' | '.join(ALIGN_MODES)}, got {align!r}")
    gt_sync, est_sync = _associate(est, gt, max_diff)
    est_poses = np.array(est_sync.poses_se3)
    motionless = align != "none" and _is_motionless(est_sync.positions_xyz)
    if align == "none":
        alignment = Sim3.identity()
    elif motionless:
        alignment = _align_motionless(est_poses, np.array(gt_sync.poses_se3), with_scale=align == "sim3")
    else:
        try:
            rotation, translation, scale = est_sync.align(gt_sync, correct_scale=align == "sim3")
        except GeometryException as e:
            hint = _few_matched(est, gt, gt_sync.num_poses, max_diff)
            raise AlignmentError(f"{align} alignment is not unique: the {gt_sync.num_poses} associated estimate "
                                 f"positions are collinear ({e}){hint}") from e
        alignment = Sim3(rotation, translation, float(scale))
    return AlignedTrajectories(timestamps=gt_sync.timestamps, est_poses=alignment.apply_poses(est_poses),
                               gt_poses=np.array(gt_sync.poses_se3), alignment=alignment, motionless=motionless)


def gt_positions_on(est: tuple[np.ndarray, np.ndarray], gt_timestamps: np.ndarray,
                    gt_poses: np.ndarray | None) -> np.ndarray | None:
    """The GT camera positions Sim(3)-aligned onto the estimate `est` (timestamps, poses), to be drawn beside it;
    None without GT, with fewer than 3 GT poses (NaN where a frame found no GT pose by timestamp), or when
    no alignment is unique."""
    if gt_poses is None:
        return None
    known = np.isfinite(gt_poses).all(axis=(1, 2))
    if known.sum() < 3:
        return None
    try:
        return align_trajectories((gt_timestamps[known], gt_poses[known]), est).est_poses[:, :3, 3]
    except ValueError:
        return None


def ate(est: TrajectoryInput, gt: TrajectoryInput, align: str = "sim3", max_diff: float = 0.02) -> dict:
    """ATE/ARE statistics of `est` against `gt` (evo's APE on translation and rotation angle).

    Keys: `ate_rmse_m`, `ate_mean_m`, `ate_median_m`, `are_rmse_deg` (after the same alignment, as evo
    reports it), `are_orient_rmse_deg` (after the rotation that best aligns the orientations, see
    `orientation_error_deg`), `scale` (the Sim(3) scale; 1 for se3/none; None for a motionless estimate,
    whose scale nothing determines), `num_pairs`, `ate_static_m` (see `static_baseline`, over the
    associated GT poses).
    """
    aligned = align_trajectories(est, gt, align, max_diff)
    gt_traj = PoseTrajectory3D(poses_se3=list(aligned.gt_poses), timestamps=aligned.timestamps)
    est_traj = PoseTrajectory3D(poses_se3=list(aligned.est_poses), timestamps=aligned.timestamps)
    trans = _ape(gt_traj, est_traj, metrics.PoseRelation.translation_part)
    rot = _ape(gt_traj, est_traj, metrics.PoseRelation.rotation_angle_deg)
    undetermined_scale = aligned.motionless and align == "sim3"
    return {
        "ate_rmse_m": float(trans["rmse"]),
        "ate_mean_m": float(trans["mean"]),
        "ate_median_m": float(trans["median"]),
        "are_rmse_deg": float(rot["rmse"]),
        "are_orient_rmse_deg": orientation_error_deg(aligned.est_poses, aligned.gt_poses),
        "scale": None if undetermined_scale else aligned.alignment.scale,
        "num_pairs": int(gt_traj.num_poses),
        "ate_static_m": static_baseline(gt_traj.positions_xyz),
    }


def orientation_error_deg(est_poses: np.ndarray, gt_poses: np.ndarray) -> float:
    """RMS rotation error after the one global rotation that best aligns the orientations.

    The position-based alignment fixes the world rotation from the camera centres; when they barely
    move (TUM fr1/rpy: ~4 cm of a rotation-dominant motion) that rotation is poorly determined and
    `are_rmse_deg` mostly measures the alignment. This aligns with the chordal mean of
    R_gt R_est^T instead (the orientations' own least-squares fit), so it measures the estimate.
    """
    R_est, R_gt = est_poses[:, :3, :3], gt_poses[:, :3, :3]
    align = nearest_rotation(np.einsum("nij,nkj->ik", R_gt, R_est))
    relative = np.einsum("nji,jk,nkl->nil", R_gt, align, R_est)
    cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.sqrt(np.mean(np.degrees(np.arccos(cos)) ** 2)))


def _associate(est: TrajectoryInput, gt: TrajectoryInput, max_diff: float):
    traj_est = load_trajectory(est, "estimated trajectory")
    traj_gt = load_trajectory(gt, "ground-truth trajectory")
    try:
        return sync.associate_trajectories(traj_gt, traj_est, max_diff=max_diff)
    except sync.SyncException as e:
        raise AlignmentError(f"no estimated pose lies within {max_diff} s of a ground-truth pose ({e})") from e


def _few_matched(est: TrajectoryInput, gt: TrajectoryInput, matched: int, max_diff: float) -> str:
    """A hint when few estimated poses found a GT pose: the two trajectories' clocks usually differ."""
    est_stamps = load_trajectory(est, "estimated trajectory").timestamps
    gt_stamps = load_trajectory(gt, "ground-truth trajectory").timestamps
    if matched >= 0.5 * len(est_stamps):
        return ""
    return (f"; only {matched} of {len(est_stamps)} estimated poses lie within {max_diff} s of a GT pose "
            f"(estimate {est_stamps.min():.3f}-{est_stamps.max():.3f} s, GT {gt_stamps.min():.3f}-"
            f"{gt_stamps.max():.3f} s): do both use one clock? An image folder's timestamps are its frame numbers")


def _ape(gt: PoseTrajectory3D, est: PoseTrajectory3D, relation: metrics.PoseRelation) -> dict:
    ape = metrics.APE(relation)
    ape.process_data((gt, est))
    return ape.get_all_statistics()


def _is_motionless(positions: np.ndarray) -> bool:
    centroid = positions.mean(axis=0)
    return static_baseline(positions) <= _MOTIONLESS_RTOL * max(1.0, float(np.linalg.norm(centroid)))


def _align_motionless(est_poses: np.ndarray, gt_poses: np.ndarray, with_scale: bool) -> Sim3:
    """Optimal alignment of a motionless estimate, where positions determine no rotation and no scale.

    Any rotation and scale put the one estimated position on the GT centroid, which is the best place.
    The rotation is chosen to align the orientations (chordal mean of R_gt R_est^T), so `are_rmse_deg`
    still measures a rotation-only estimate fairly; the scale is 0 under Sim(3) (the estimate collapses
    onto a point) and 1 under SE(3).
    """
    rotation = nearest_rotation(np.einsum("nij,nkj->ik", gt_poses[:, :3, :3], est_poses[:, :3, :3]))
    scale = 0.0 if with_scale else 1.0
    centroid_gt = gt_poses[:, :3, 3].mean(axis=0)
    translation = centroid_gt - scale * rotation @ est_poses[:, :3, 3].mean(axis=0)
    return Sim3(rotation, translation, scale)

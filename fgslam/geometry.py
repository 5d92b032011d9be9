"""Rigid and similarity transforms, pose formats and pinhole projection.

Conventions (DESIGN.md): poses are camera-to-world ``T_wc`` as 4x4 float64 arrays (``gtsam.Pose3`` in
factors); cameras follow OpenCV (x right, y down, z forward); pixel ``(u, v)`` integer coordinates are
pixel centres; intrinsics are ``(fx, fy, cx, cy)``. The projection and pose helpers accept numpy arrays
or torch tensors (same code, so the two can never disagree) and broadcast over leading dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
import torch
from scipy.spatial.transform import Rotation

Array = np.ndarray | torch.Tensor


def _xp(x: Array):
    """The array module (numpy or torch) that ``x`` belongs to."""
    return torch if isinstance(x, torch.Tensor) else np


def _intrinsics(intrinsics) -> tuple:
    """Split ``(fx, fy, cx, cy)`` given as a sequence, array or tensor (a tensor keeps its gradient)."""
    fx, fy, cx, cy = (intrinsics[i] for i in range(4))
    return fx, fy, cx, cy


# ---------------------------------------------------------------------------------------------- poses


def invert_pose(T: Array) -> Array:
    """Inverse of rigid transforms ``(..., 4, 4)`` using ``R^T`` (exact, unlike a general inverse)."""
    xp = _xp(T)
    R_inv = T[..., :3, :3].swapaxes(-1, -2)
    out = xp.zeros_like(T)
    out[..., :3, :3] = R_inv
    out[..., :3, 3] = -(R_inv @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def relative_pose(T_wa: Array, T_wb: Array) -> Array:
    """``T_ab = T_wa^-1 T_wb``: pose of camera b in camera a's frame (maps b's points into a)."""
    return invert_pose(T_wa) @ T_wb


def transform_points(T: Array, points: Array) -> Array:
    """Apply 4x4 transforms ``(..., 4, 4)`` to points ``(..., 3)`` (broadcasting leading dims)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    if R.ndim == 2:
        return points @ R.swapaxes(-1, -2) + t
    return (R @ points[..., None])[..., 0] + t


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle in degrees of rotation matrices ``(..., 3, 3)`` (numerically safe near 0 and 180)."""
    R = np.asarray(R, dtype=np.float64)
    return np.degrees(np.linalg.norm(Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec(), axis=-1)).reshape(
        R.shape[:-2]
    )


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (SVD projection): poses read from text files are orthonormal only to
    their printed precision, and gtsam.Rot3 expects an exact rotation."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.ones(U.shape[:-1])
    D[..., -1] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[..., None, :]) @ Vt


def pose3_to_matrix(pose: gtsam.Pose3) -> np.ndarray:
    """``gtsam.Pose3`` -> 4x4 float64."""
    return np.asarray(pose.matrix(), dtype=np.float64)


def matrix_to_pose3(T: np.ndarray) -> gtsam.Pose3:
    """4x4 -> ``gtsam.Pose3`` (rotation re-orthonormalised)."""
    T = np.asarray(T, dtype=np.float64)
    return gtsam.Pose3(gtsam.Rot3(nearest_rotation(T[:3, :3])), T[:3, 3].copy())


def matrix_to_tum(T: np.ndarray) -> np.ndarray:
    """Poses ``(..., 4, 4)`` -> TUM rows ``(..., 7)``: tx ty tz qx qy qz qw (scalar-last, qw >= 0)."""
    T = np.asarray(T, dtype=np.float64)
    flat = T.reshape(-1, 4, 4)
    q = Rotation.from_matrix(nearest_rotation(flat[:, :3, :3])).as_quat()
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return np.concatenate([flat[:, :3, 3], q], axis=1).reshape(T.shape[:-2] + (7,))


def tum_to_matrix(tum: np.ndarray) -> np.ndarray:
    """TUM rows ``(..., 7)`` (tx ty tz qx qy qz qw; quaternion normalised here) -> poses ``(..., 4, 4)``."""
    tum = np.asarray(tum, dtype=np.float64)
    flat = tum.reshape(-1, 7)
    T = np.tile(np.eye(4), (len(flat), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(flat[:, 3:]).as_matrix()
    T[:, :3, 3] = flat[:, :3]
    return T.reshape(tum.shape[:-1] + (4, 4))


def interpolate_pose(T_a: np.ndarray, T_b: np.ndarray, alpha: float) -> np.ndarray:
    """Pose at fraction ``alpha`` from ``T_a`` to ``T_b``: linear translation, spherical rotation."""
    rotations = Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]]))
    T = np.eye(4)
    T[:3, :3] = (rotations[0]
                 * Rotation.from_rotvec(alpha * (rotations[0].inv() * rotations[1]).as_rotvec())).as_matrix()
    T[:3, 3] = (1.0 - alpha) * T_a[:3, 3] + alpha * T_b[:3, 3]
    return T


# --------------------------------------------------------------------------------------------- Sim(3)


@dataclass(frozen=True)
class Sim3:
    """Similarity ``x -> s R x + t``: how a monocular (scale-free) trajectory relates to metric GT."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0

    @classmethod
    def identity(cls) -> Sim3:
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def from_matrix(cls, M: np.ndarray) -> Sim3:
        """From a 4x4 ``[[s R, t], [0, 1]]``."""
        M = np.asarray(M, dtype=np.float64)
        scale = float(np.cbrt(np.linalg.det(M[:3, :3])))
        if not scale > 0:
            raise ValueError(f"not a similarity transform (det of the 3x3 block is {scale ** 3:g})")
        return cls(nearest_rotation(M[:3, :3] / scale), M[:3, 3].copy(), scale)

    @property
    def matrix(self) -> np.ndarray:
        """4x4 ``[[s R, t], [0, 1]]``."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation
        M[:3, 3] = self.translation
        return M

    def inverse(self) -> Sim3:
        R_inv = self.rotation.T
        return Sim3(R_inv, -(R_inv @ self.translation) / self.scale, 1.0 / self.scale)

    def __matmul__(self, other: Sim3) -> Sim3:
        """Composition: ``(self @ other)(x) = self(other(x))``."""
        return Sim3(
            self.rotation @ other.rotation,
            self.scale * (self.rotation @ other.translation) + self.translation,
            self.scale * other.scale,
        )

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        """Transform points ``(..., 3)``."""
        return self.scale * (np.asarray(points) @ self.rotation.T) + self.translation

    def apply_poses(self, T_wc: np.ndarray) -> np.ndarray:
        """Map camera poses ``(..., 4, 4)`` into the target frame; they stay rigid (the camera centre
        moves like a point, the orientation rotates by R, the scale only acts on positions)."""
        T = np.array(T_wc, dtype=np.float64, copy=True)
        T[..., :3, :3] = self.rotation @ T[..., :3, :3]
        T[..., :3, 3] = self.apply_points(T[..., :3, 3])
        return T


# ----------------------------------------------------------------------------------------- projection


def project(points: Array, intrinsics) -> tuple[Array, Array]:
    """Camera points ``(..., 3)`` -> pixels ``(..., 2)`` and depth z ``(...)``. Points behind the camera
    project too (with z <= 0); callers mask on the returned depth."""
    fx, fy, cx, cy = _intrinsics(intrinsics)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return _xp(points).stack([fx * x / z + cx, fy * y / z + cy], axis=-1), z


def unproject(pixels: Array, depth: Array, intrinsics) -> Array:
    """Pixels ``(..., 2)`` with depth z ``(...)`` -> camera points ``(..., 3)``."""
    fx, fy, cx, cy = _intrinsics(intrinsics)
    x = (pixels[..., 0] - cx) / fx
    y = (pixels[..., 1] - cy) / fy
    return _xp(pixels).stack([x * depth, y * depth, depth + 0.0 * x], axis=-1)


def unproject_inverse_depth(pixels: Array, inverse_depth: Array, intrinsics) -> Array:
    """Pixels ``(..., 2)`` with inverse depth ``d = 1/z`` -> camera points ``K^-1 [u, v, 1] / d``."""
    return unproject(pixels, 1.0 / inverse_depth, intrinsics)


def pixel_grid(height: int, width: int, like: Array | None = None) -> Array:
    """Pixel-centre coordinates ``(H, W, 2)`` as (u, v); float64 numpy, or a tensor matching ``like``."""
    if isinstance(like, torch.Tensor):
        v, u = torch.meshgrid(
            torch.arange(height, dtype=like.dtype, device=like.device),
            torch.arange(width, dtype=like.dtype, device=like.device),
            indexing="ij",
        )
        return torch.stack([u, v], dim=-1)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    return np.stack([u, v], axis=-1)


def depth_to_points(depth: Array, intrinsics) -> Array:
    """Depth map ``(H, W)`` -> camera points ``(H, W, 3)`` (zero depth gives the camera centre)."""
    return unproject(pixel_grid(depth.shape[0], depth.shape[1], like=depth), depth, intrinsics)

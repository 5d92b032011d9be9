"""Quaternion helpers (wxyz, Hamilton convention, as the rasterizer takes them)."""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b (broadcasting); rotates by b first, then a."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], dim=-1)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4), normalised here."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], dim=-1
    ).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(rotation: np.ndarray) -> torch.Tensor:
    """wxyz quaternion (float64) of a 3x3 rotation matrix."""
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return torch.tensor([w, x, y, z], dtype=torch.float64)

"""Camera pose corrections as twists, for photometric pose refinement through the rasterizer.

A correction xi = (omega, v) in R^6 (rotation first, radians; translation in world units) acts on the
world-to-camera transform from the camera side: viewmat' = exp(xi^) viewmat. The exponential is
`torch.linalg.matrix_exp` of the 4x4 twist matrix: exact, differentiable at xi = 0 (where Rodrigues'
closed form divides by the angle), and cheap for one 4x4 matrix per step.
"""
from __future__ import annotations

import numpy as np
import torch


def twist_matrix(xi: torch.Tensor) -> torch.Tensor:
    """(6,) twist (omega, v) -> (4, 4) element of se(3)."""
    wx, wy, wz, vx, vy, vz = xi.unbind(-1)
    zero = torch.zeros_like(wx)
    return torch.stack([
        torch.stack([zero, -wz, wy, vx]),
        torch.stack([wz, zero, -wx, vy]),
        torch.stack([-wy, wx, zero, vz]),
        torch.stack([zero, zero, zero, zero]),
    ])


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """(6,) twist -> (4, 4) rigid transform exp(xi^), differentiable."""
    return torch.linalg.matrix_exp(twist_matrix(xi))


def corrected_pose(T_wc: np.ndarray, xi: torch.Tensor) -> np.ndarray:
    """The camera-to-world pose whose world-to-camera transform is exp(xi^) inv(T_wc)."""
    delta = se3_exp(xi.detach().to(torch.float64)).numpy()
    return T_wc @ np.linalg.inv(delta)

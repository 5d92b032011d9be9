"""Real spherical harmonics up to degree 3, in the convention of the original 3DGS.

Colours are stored as SH coefficients per Gaussian and evaluated for the direction from the camera
centre to the Gaussian before rasterizing, so the rasterizer only ever sees RGB. The basis order and
signs follow 3DGS so that `f_dc_*` / `f_rest_*` in exported PLY files mean what viewers expect.
"""
from __future__ import annotations

import math

import torch

SH_C0 = 0.5 / math.sqrt(math.pi)
SH_C1 = math.sqrt(3.0 / (4.0 * math.pi))
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
         0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)
MAX_DEGREE = 3


def num_coefficients(degree: int) -> int:
    if not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"SH degree must be in 0..{MAX_DEGREE}, got {degree}")
    return (degree + 1) ** 2


def sh_basis(directions: torch.Tensor, degree: int) -> torch.Tensor:
    """Basis values (M, (degree+1)^2) for unit `directions` (M, 3)."""
    num_coefficients(degree)
    x, y, z = directions.unbind(-1)
    terms = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        terms += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        terms += [SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy),
                  SH_C2[3] * x * z, SH_C2[4] * (xx - yy)]
    if degree >= 3:
        terms += [SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z,
                  SH_C3[2] * y * (4 * zz - xx - yy), SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
                  SH_C3[4] * x * (4 * zz - xx - yy), SH_C3[5] * z * (xx - yy),
                  SH_C3[6] * x * (xx - 3 * yy)]
    return torch.stack(terms, dim=-1)


def sh_to_rgb(coefficients: torch.Tensor, directions: torch.Tensor) -> torch.Tensor:
    """RGB (M, 3) from coefficients (M, K, 3) seen along unit `directions` (M, 3).

    The +0.5 offset and clamp at zero are the 3DGS convention (DC = 0 means mid grey).
    """
    degree = math.isqrt(coefficients.shape[1]) - 1
    if (degree + 1) ** 2 != coefficients.shape[1]:
        raise ValueError(f"SH coefficients: {coefficients.shape[1]} is not a square count")
    basis = sh_basis(directions, degree)
    return torch.clamp_min((basis.unsqueeze(-1) * coefficients).sum(dim=1) + 0.5, 0.0)


def rgb_to_dc(rgb: torch.Tensor) -> torch.Tensor:
    """DC coefficient that reproduces `rgb` from every direction."""
    return (rgb - 0.5) / SH_C0

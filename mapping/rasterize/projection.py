"""EWA projection of 3D Gaussians to screen-space ellipses (torch, differentiable by autograd).

Both compositing backends (`torch` and `cpu`) share this step: it is cheap and vectorised, so autograd
handles its backward, while the expensive per-pixel work lives in the compositors.

Conventions: pinhole camera, pixel (u, v) has its centre at (u + 0.5, v + 0.5), a camera point (x, y, z)
projects to (fx x / z + cx, fy y / z + cy). The 2D covariance is J W Sigma W^T J^T + 0.3 I (the 3DGS
low-pass dilation, no opacity compensation), with the Jacobian evaluated at x/z and y/z clamped to 1.3x the
image's half-extent on each side (as 3DGS and gsplat do, so that far off-screen Gaussians do not blow up).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from mapping.quaternion import quat_to_matrix

LOW_PASS_DILATION = 0.3   # pixels^2 added to the 2D covariance
JACOBIAN_CLAMP = 1.3      # x/z, y/z are clamped to this multiple of the image's half-extent
SIGMA_EXTENT = 3.0        # screen-space radius used for tile binning, in standard deviations


@dataclass
class Projection:
    """Screen-space Gaussians, only those strictly between the near and far planes.

    indices (M,) long: rows of the input arrays; means2d (M,2) pixels; conics (M,3) = (a, b, c) of the
    inverse 2D covariance [[a, b], [b, c]]; depths (M,) camera z; radii (M,) 3-sigma radius in pixels
    (detached: binning is not differentiable).
    """
    indices: torch.Tensor
    means2d: torch.Tensor
    conics: torch.Tensor
    depths: torch.Tensor
    radii: torch.Tensor


def project_gaussians(means, quats, scales, viewmat, intrinsics, width, height, near, far) -> Projection:
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    rot_cw = viewmat[:3, :3].to(means.dtype)
    t_cw = viewmat[:3, 3].to(means.dtype)
    points_cam = means @ rot_cw.T + t_cw
    lim_x_neg, lim_x_pos = JACOBIAN_CLAMP * cx / fx, JACOBIAN_CLAMP * (width - cx) / fx
    lim_y_neg, lim_y_pos = JACOBIAN_CLAMP * cy / fy, JACOBIAN_CLAMP * (height - cy) / fy
    with torch.no_grad():
        indices = _touching_rows(points_cam, scales, intrinsics, width, height, near, far)
    x, y, z = points_cam[indices].unbind(-1)

    rs = quat_to_matrix(quats[indices]) * scales[indices][:, None, :]          # R S
    cov_cam = rot_cw @ (rs @ rs.transpose(1, 2)) @ rot_cw.T

    tx = z * torch.clamp(x / z, -lim_x_neg, lim_x_pos)
    ty = z * torch.clamp(y / z, -lim_y_neg, lim_y_pos)
    zeros = torch.zeros_like(z)
    jac = torch.stack([fx / z, zeros, -fx * tx / (z * z),
                       zeros, fy / z, -fy * ty / (z * z)], dim=-1).reshape(-1, 2, 3)
    cov2d = jac @ cov_cam @ jac.transpose(1, 2)
    a = cov2d[:, 0, 0] + LOW_PASS_DILATION
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + LOW_PASS_DILATION
    det = a * c - b * b
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)

    with torch.no_grad():
        mid = 0.5 * (a + c)
        lambda_max = mid + torch.sqrt(torch.clamp(mid * mid - det, min=0.0))
        radii = SIGMA_EXTENT * torch.sqrt(lambda_max)

    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)
    return Projection(indices=indices, means2d=means2d, conics=conics, depths=z, radii=radii)


def visible_rows(means, scales, viewmat, intrinsics, width, height, near, far) -> torch.Tensor:
    """Rows of the Gaussians that may touch the image: the cull `project_gaussians` applies, without
    gradients. A caller that gathers only these rows before activating and projecting them (the
    mapper's active set) renders the same image and the same gradients at a cost that follows the
    view instead of the size of the whole map."""
    with torch.no_grad():
        points_cam = means @ viewmat[:3, :3].to(means.dtype).T + viewmat[:3, 3].to(means.dtype)
        return _touching_rows(points_cam, scales, intrinsics, width, height, near, far)


def _touching_rows(points_cam, scales, intrinsics, width, height, near, far) -> torch.Tensor:
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    lim_x = JACOBIAN_CLAMP * max(cx, width - cx) / fx
    lim_y = JACOBIAN_CLAMP * max(cy, height - cy) / fy
    bound = _radius_bound(points_cam[:, 2], scales.max(dim=1).values, fx, fy, lim_x, lim_y)
    return torch.nonzero(_may_touch_image(points_cam, bound, fx, fy, cx, cy, width, height, near, far)).squeeze(1)


def _radius_bound(z, max_scale, fx, fy, lim_x, lim_y):
    """An upper bound on the 3-sigma screen radius of each Gaussian, from its camera depth and largest
    scale alone: lambda_max(J Sigma J^T) <= ||J||_F^2 s_max^2, with ||J||_F bounded through the clamp."""
    jac_sq = (fx * fx * (1.0 + lim_x * lim_x) + fy * fy * (1.0 + lim_y * lim_y)) / (z * z).clamp_min(1e-30)
    return SIGMA_EXTENT * torch.sqrt(jac_sq * max_scale * max_scale + LOW_PASS_DILATION)


def _may_touch_image(points_cam, bound, fx, fy, cx, cy, width, height, near, far):
    """Gaussians between the planes whose bounded 3-sigma square can reach the image. The rest touch no
    tile, so leaving them out of the projection changes no output; it makes a view's cost follow what
    it sees instead of the size of the whole map."""
    z = points_cam[:, 2]
    depth_ok = (z > near) & (z < far)
    safe_z = torch.where(depth_ok, z, torch.ones_like(z))
    u = fx * points_cam[:, 0] / safe_z + cx
    v = fy * points_cam[:, 1] / safe_z + cy
    return depth_ok & (u + bound > 0) & (u - bound < width) & (v + bound > 0) & (v - bound < height)

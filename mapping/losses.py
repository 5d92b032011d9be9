"""Mapping losses: colour (L1 + SSIM), depth against the proxy, and an isotropic scale regulariser.

SSIM is the Gaussian-window SSIM of Wang et al. (11 taps, sigma 1.5, K1 0.01, K2 0.03) averaged over
the window-valid interior, i.e. the same number as `skimage.metrics.structural_similarity(...,
gaussian_weights=True, use_sample_covariance=False, data_range=1)`; it serves as the loss and as
the evaluation metric.
"""
from __future__ import annotations

import functools

import torch

_WINDOW = 11
_SIGMA = 1.5


@functools.lru_cache(maxsize=8)
def _band(n: int) -> torch.Tensor:
    """(n - 10, n) matrix whose rows are the 11-tap Gaussian at every valid offset.

    Filtering as `band_h @ image @ band_w.T` is the separable 'valid' convolution; on CPU it is
    several times faster than torch's grouped conv2d at these sizes, forward and backward.
    """
    if n < _WINDOW:
        raise ValueError(f"ssim: images must be at least {_WINDOW} pixels on each side, got {n}")
    x = torch.arange(_WINDOW, dtype=torch.float64) - _WINDOW // 2
    g = torch.exp(-x ** 2 / (2 * _SIGMA ** 2))
    g = (g / g.sum()).to(torch.float32)
    band = torch.zeros(n - _WINDOW + 1, n)
    for i in range(n - _WINDOW + 1):
        band[i, i:i + _WINDOW] = g
    return band


def ssim(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean SSIM of two images (C, H, W) in [0, 1]."""
    if a.shape != b.shape or a.dim() != 3:
        raise ValueError(f"ssim: expected two (C, H, W) images of one shape, got "
                         f"{tuple(a.shape)} and {tuple(b.shape)}")
    band_h, band_w = _band(a.shape[1]).to(a.dtype), _band(a.shape[2]).to(a.dtype)
    stack = torch.stack([a, b, a * a, b * b, a * b])                  # (5, C, H, W)
    mu_a, mu_b, aa, bb, ab = band_h @ stack @ band_w.T
    var_a, var_b, cov = aa - mu_a ** 2, bb - mu_b ** 2, ab - mu_a * mu_b
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    value = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / (
        (mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))
    return value.mean()


def colour_loss(rendered: torch.Tensor, target: torch.Tensor, lambda_ssim: float) -> torch.Tensor:
    """`(1 - l) L1 + l (1 - SSIM)`."""
    l1 = (rendered - target).abs().mean()
    if lambda_ssim == 0.0:
        return l1
    return (1.0 - lambda_ssim) * l1 + lambda_ssim * (1.0 - ssim(rendered, target))


def depth_loss(accumulated_depth: torch.Tensor, alpha: torch.Tensor, proxy: torch.Tensor,
               scale: float) -> torch.Tensor:
    """Mean |sum(w z) - alpha * proxy| over pixels with a valid proxy (> 0), divided by `scale`.

    Comparing the accumulated depth with alpha times the proxy equals alpha * |expected depth -
    proxy| without dividing by alpha, so the gradient stays bounded at silhouettes and transparent
    pixels are not pulled to the proxy (the colour loss decides coverage). Dividing by the scene
    scale makes the weight independent of the arbitrary monocular scale.
    """
    proxy = proxy.reshape(accumulated_depth.shape)
    valid = proxy > 0
    if not bool(valid.any()):
        return accumulated_depth.sum() * 0.0
    residual = (accumulated_depth - alpha.reshape(accumulated_depth.shape) * proxy)[valid]
    return residual.abs().mean() / scale


def isotropic_loss(log_scales: torch.Tensor, scale: float) -> torch.Tensor:
    """Mean |s - mean(s)| over the three axes of every Gaussian (discourages needles), divided by
    the scene scale for the same reason as the depth loss."""
    if log_scales.shape[0] == 0:
        return log_scales.sum() * 0.0
    scales = torch.exp(log_scales)
    return (scales - scales.mean(dim=1, keepdim=True)).abs().mean() / scale


def psnr(rendered: torch.Tensor, target: torch.Tensor) -> float:
    mse = float(((rendered.clamp(0, 1) - target) ** 2).mean())
    return float("inf") if mse == 0 else -10.0 * float(torch.log10(torch.tensor(mse)))

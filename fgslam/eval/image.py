"""Rendering quality: PSNR, SSIM and LPIPS of a rendered image against the captured one.

Images are HxWx3 (or HxW) float RGB in [0, 1], numpy, as the data side produces them.
SSIM is scikit-image's `structural_similarity` with Wang et al.'s (2004) settings, the ones 3DGS-SLAM
papers use: 11x11 Gaussian window, sigma 1.5, population covariance, K1 = 0.01, K2 = 0.03, averaged over
channels. skimage averages the SSIM map without the 5-pixel border (3DGS code zero-pads instead), so
values can differ from papers' in the third decimal.
LPIPS is the `lpips` package (AlexNet backbone by default) and runs only when that package and the
torchvision backbone weights are present offline; otherwise it reports None with the reason, never a
stand-in number.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import numpy as np
from skimage.metrics import structural_similarity

from fgslam.errors import ConfigError

# lpips `net` name -> torchvision weights enum holding the backbone checkpoint's download URL.
_LPIPS_BACKBONES = {"alex": "AlexNet_Weights", "vgg": "VGG16_Weights", "squeeze": "SqueezeNet1_1_Weights"}


def psnr(pred: np.ndarray, gt: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB for data range 1: `-10 log10(MSE)`; inf for identical images."""
    pred, gt = _check_pair(pred, gt)
    mse = float(np.mean((pred - gt) ** 2))
    return float("inf") if mse == 0.0 else float(-10.0 * np.log10(mse))


def ssim(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean structural similarity (1 for identical images), see the module note for the settings."""
    pred, gt = _check_pair(pred, gt)
    return float(structural_similarity(gt, pred, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                       use_sample_covariance=False,
                                       channel_axis=-1 if gt.ndim == 3 else None))


def lpips_or_none(pred: np.ndarray, gt: np.ndarray, net: str = "alex") -> tuple[float | None, str | None]:
    """LPIPS distance (lower is better) as `(value, None)`, or `(None, reason)` when it cannot be computed."""
    pred, gt = _check_pair(pred, gt)
    if pred.ndim != 3:
        raise ValueError(f"LPIPS needs HxWx3 colour images, got shape {pred.shape}")
    reason = lpips_unavailable_reason(net)
    if reason is not None:
        return None, reason
    import torch

    def to_tensor(img: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].float()

    with torch.no_grad():
        value = _lpips_model(net)(to_tensor(pred), to_tensor(gt), normalize=True)
    return float(value.item()), None


def lpips_unavailable_reason(net: str = "alex") -> str | None:
    """Why LPIPS with backbone `net` cannot run offline here, or None when it can."""
    if net not in _LPIPS_BACKBONES:
        raise ConfigError(f"LPIPS net (eval.lpips_net): expected one of {sorted(_LPIPS_BACKBONES)}, got {net!r}")
    for package in ("lpips", "torchvision"):
        if importlib.util.find_spec(package) is None:
            return f"the '{package}' package is not installed"
    import torch
    import torchvision.models

    url = getattr(torchvision.models, _LPIPS_BACKBONES[net]).IMAGENET1K_V1.url
    checkpoint = Path(torch.hub.get_dir()) / "checkpoints" / Path(url).name
    if not checkpoint.is_file():
        return f"LPIPS backbone weights not found offline at {checkpoint} (download {url})"
    return None


@functools.cache
def _lpips_model(net: str):
    """Build once per process: constructing the backbone costs far more than one evaluation."""
    import lpips

    return lpips.LPIPS(net=net, verbose=False).eval()


def _check_pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or gt.ndim not in (2, 3) or (gt.ndim == 3 and gt.shape[2] != 3):
        raise ValueError(f"images must both be HxW or HxWx3 of the same size, got {pred.shape} and {gt.shape}")
    for name, img in (("rendered", pred), ("ground-truth", gt)):
        if not np.isfinite(img).all() or img.min() < 0.0 or img.max() > 1.0:
            raise ValueError(f"{name} image must be finite and within [0, 1] (clip renders first)")
    return pred, gt

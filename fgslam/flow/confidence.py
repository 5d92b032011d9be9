"""Per-pixel flow confidence in [0, 1] from forward-backward consistency and photometric error.

For pixel ``p`` of image 1 with forward flow ``f`` and backward flow ``b`` (image 2 -> image 1),
``q = p + f(p)`` and ``b_q = b(q)`` (bilinear):

    e_fb(p)   = || f(p) + b_q ||                                   (px; 0 for a consistent pair)
    s_fb(p)^2 = sigma_fb^2 + kappa^2 (||f(p)||^2 + ||b_q||^2)     (tolerance grows with motion)
    e_ph(p)   = mean over RGB of | I1(p) - I2(q) |                 (intensities in [0, 1])

    confidence(p) = inside(q) * exp(-e_fb^2 / (2 s_fb^2)) * exp(-e_ph / sigma_ph)

``inside(q)`` is 0 where the flow leaves image 2. Without a backward flow the first factor is 1.
The motion-scaled tolerance is the forward-backward test of Sundaram et al. (ECCV 2010); occluded
and mismatched pixels fail it because their backward flow follows the occluder, not them.
"""

from __future__ import annotations

import numpy as np

from fgslam.flow.warp import inside, sample, target_coordinates

SIGMA_FB_PX = 1.0
KAPPA_FB = 0.05
SIGMA_PHOTO = 0.1


def flow_confidence(img1: np.ndarray, img2: np.ndarray, forward: np.ndarray,
                    backward: np.ndarray | None = None, sigma_fb: float = SIGMA_FB_PX,
                    kappa: float = KAPPA_FB, sigma_photo: float = SIGMA_PHOTO) -> np.ndarray:
    """Confidence ``(H, W)`` float32 of ``forward`` (img1 -> img2), formula in the module docstring."""
    h, w = forward.shape[:2]
    coords = target_coordinates(forward)
    photo_error = np.abs(img1 - sample(img2, coords)).mean(axis=-1)
    confidence = np.exp(-photo_error / sigma_photo)
    if backward is not None:
        back_at_target = sample(backward, coords)
        fb_error_sq = np.sum((forward + back_at_target) ** 2, axis=-1)
        tolerance_sq = sigma_fb ** 2 + kappa ** 2 * (np.sum(forward ** 2, axis=-1)
                                                     + np.sum(back_at_target ** 2, axis=-1))
        confidence = confidence * np.exp(-0.5 * fb_error_sq / tolerance_sq)
    confidence = np.where(inside(coords, h, w), confidence, 0.0)
    return confidence.astype(np.float32)

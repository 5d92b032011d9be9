"""Dense flow arithmetic on numpy arrays: sampling, image warping, composition and inversion.

Flows are ``(H, W, 2)`` float32 (x, y) in pixels; pixel ``p`` of the source corresponds to ``p + flow(p)``
in the target. Sampling uses OpenCV's bilinear ``remap`` (fast on CPU), clamping at the border.
"""

from __future__ import annotations

import cv2
import numpy as np


def target_coordinates(flow: np.ndarray) -> np.ndarray:
    """Absolute target positions ``p + flow(p)`` as ``(H, W, 2)`` float32."""
    h, w = flow.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return np.stack([u, v], axis=-1) + flow.astype(np.float32)


def sample(field: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``field`` (H, W[, C]) at ``coords`` (H', W', 2), border values outside."""
    coords = coords.astype(np.float32)
    return cv2.remap(np.ascontiguousarray(field, dtype=np.float32), coords[..., 0], coords[..., 1],
                     interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def backward_warp(image: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """``image`` resampled at ``p + flow(p)``: the target image seen from the source's pixel grid."""
    return sample(image, target_coordinates(flow))


def inside(coords: np.ndarray, height: int, width: int) -> np.ndarray:
    """Boolean mask of coordinates within the image's pixel-centre extent."""
    u, v = coords[..., 0], coords[..., 1]
    return (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)


def compose(residual: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Flow of ``p -> p + r(p) + base(p + r(p))``.

    ``residual`` was estimated against the target warped by ``base`` (``backward_warp(img2, base)``),
    so its end points live on that warped image's grid, where ``base`` maps them into the target.
    """
    return (residual + sample(base, target_coordinates(residual))).astype(np.float32)


def invert(flow: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Approximate inverse flow ``b`` with ``b(q) = -flow(q + b(q))`` by fixed-point iteration.

    Used to hand the backward pass an initial flow; exact where the flow is smooth and one-to-one,
    a plausible guess elsewhere (the backward estimate refines it anyway).
    """
    back = -flow.astype(np.float32)
    for _ in range(iterations):
        back = -sample(flow, target_coordinates(back))
    return back

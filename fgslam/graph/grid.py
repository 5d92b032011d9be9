"""Grid geometry of the keyframe graph: flow pooling, flow prediction from poses + inverse depth.

The tracker works on a grid at 1/stride of the tracking image. Grid pixel (u, v) covers image
pixels [stride*u, stride*u + stride), so its centre is image pixel stride*u + (stride-1)/2; grid
intrinsics follow from that (cx_g = (cx - (stride-1)/2) / stride), and a flow target pooled from an
image-resolution flow lands in the same coordinates the factors project into.
"""
from __future__ import annotations

import cv2
import numpy as np

from fgslam.geometry import pixel_grid, project, unproject_inverse_depth


def grid_intrinsics(intrinsics, stride: int) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of the 1/stride grid whose pixel centres are block centres of the image."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    half = (stride - 1) / 2.0
    return fx / stride, fy / stride, (cx - half) / stride, (cy - half) / stride


def border_mask(flow: np.ndarray, border: int) -> np.ndarray:
    """(H, W) bool: pixel and its flow target both at least `border` pixels inside the image.

    Patch-based flow (DIS) clamps its patches at the image border, so flow whose source or target
    patch reaches the border comes out too short along the motion. Measured on TUM fr1/rpy at
    320x240 (GT flow from GT depth and poses, 3-frame gap, geometry-initialised DIS): targets
    within 8 px of the border -1.2 px along the motion, sources within 8 px -0.7 px, interior
    +0.06 px, with barely lower confidence (0.71 vs 0.76). On rotation-heavy motion that bias
    shortens every rotation (all border pixels move the same way), so such pixels get no weight.
    """
    height, width = flow.shape[:2]
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    tu, tv = u + flow[..., 0], v + flow[..., 1]
    lo_u, hi_u, lo_v, hi_v = border, width - 1 - border, border, height - 1 - border
    return ((u >= lo_u) & (u <= hi_u) & (v >= lo_v) & (v <= hi_v)
            & (tu >= lo_u) & (tu <= hi_u) & (tv >= lo_v) & (tv <= hi_v))


def pool_flow(flow: np.ndarray, confidence: np.ndarray, stride: int,
              border: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Image-resolution flow -> (grid targets (h,w,2) in the grid coords of the other frame, weight (h,w)).

    Flow is averaged over each stride x stride block weighted by confidence, so a block's few
    trustworthy pixels dominate; the weight is the block's mean confidence. With `border` > 0,
    pixels whose source or target lies within `border` pixels of the image edge count as zero
    confidence (`border_mask`).
    """
    if border > 0:
        confidence = np.where(border_mask(flow, border), confidence, 0.0)
    height, width = flow.shape[:2]
    h, w = height // stride, width // stride
    flow = flow[:h * stride, :w * stride].astype(np.float64)
    conf = np.clip(confidence[:h * stride, :w * stride].astype(np.float64), 0, 1)

    def block_mean(field):      # INTER_AREA at an integer factor is the exact block mean
        return cv2.resize(field, (w, h), interpolation=cv2.INTER_AREA)

    mean_conf = block_mean(conf)
    weighted = mean_conf[..., None] > 1e-9 / (stride * stride)
    mean_flow = np.where(weighted, block_mean(flow * conf[..., None]) / np.where(weighted, mean_conf[..., None], 1.0),
                         block_mean(flow))
    return pixel_grid(h, w) + mean_flow / stride, mean_conf


def predict_targets(pose_i: np.ndarray, pose_j: np.ndarray, disparity_i: np.ndarray,
                    intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Where keyframe i's grid pixels land in j under the current geometry: ((h,w,2), valid (h,w))."""
    rel = np.linalg.inv(pose_j) @ pose_i
    pixels = pixel_grid(*disparity_i.shape)
    points = unproject_inverse_depth(pixels, np.maximum(disparity_i, 1e-6), intrinsics)
    targets, z = project(points @ rel[:3, :3].T + rel[:3, 3], intrinsics)
    valid = (z > 1e-6) & (disparity_i > 0)
    return np.where(valid[..., None], targets, pixels), valid


def predict_rotation_targets(pose_i: np.ndarray, pose_j: np.ndarray, shape: tuple[int, int], intrinsics) -> np.ndarray:
    """Where keyframe i's grid pixels would land in j under the rotation alone (points at infinity): (h,w,2)."""
    rel = np.linalg.inv(pose_j) @ pose_i
    rays = unproject_inverse_depth(pixel_grid(*shape), np.ones(shape), intrinsics)
    targets, _ = project(rays @ rel[:3, :3].T, intrinsics)
    return targets


def mean_flow_magnitude(targets: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean displacement (grid pixels) of targets from their source pixels; inf when nothing is valid."""
    magnitude = np.linalg.norm(targets - pixel_grid(*targets.shape[:2]), axis=-1)
    if valid is not None:
        if not valid.any():
            return float("inf")
        magnitude = magnitude[valid]
    return float(magnitude.mean())


def targets_to_image_flow(targets: np.ndarray, stride: int, image_size: tuple[int, int]) -> np.ndarray:
    """Grid targets -> an image-resolution flow field (H, W, 2) float32 to seed a flow method."""
    width, height = image_size
    grid_flow = ((targets - pixel_grid(*targets.shape[:2])) * stride).astype(np.float32)
    h, w = targets.shape[:2]
    flow = cv2.resize(grid_flow, (w * stride, h * stride), interpolation=cv2.INTER_LINEAR)
    if flow.shape[:2] != (height, width):
        flow = cv2.copyMakeBorder(flow, 0, height - flow.shape[0], 0, width - flow.shape[1], cv2.BORDER_REPLICATE)
    return flow

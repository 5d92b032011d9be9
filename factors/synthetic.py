"""Synthetic dense-flow windows with known truth, for the factor tests and benchmarks.

Each keyframe has its own smooth true depth map (a factor only couples a keyframe's own depths with the
poses, so no shared world surface is needed); flow targets are exact projections into the out-edge
keyframes, plus optional Gaussian noise. Keys are the keyframe indices 0..N-1.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from .reprojection import FlowEdge, pixel_rays


@dataclass
class SyntheticWindow:
    intrinsics: tuple[float, float, float, float]
    shape: tuple[int, int]
    poses: list[gtsam.Pose3]           # true T_wc
    disparities: list[np.ndarray]      # true inverse depths (H, W)
    edges: dict[int, list[FlowEdge]]   # out-edges per source keyframe

    @property
    def scene_scale(self) -> float:
        return float(np.mean([np.median(1.0 / d) for d in self.disparities]))


def neighbours(i: int, count: int, num_keyframes: int) -> list[int]:
    """The `count` keyframes nearest to i in index, the later one first on ties."""
    others = [j for j in range(num_keyframes) if j != i]
    return sorted(others, key=lambda j: (abs(j - i), j < i))[:count]


def project(pose_i: gtsam.Pose3, pose_j: gtsam.Pose3, disparity: np.ndarray, intrinsics):
    """Pixel coordinates (H, W, 2) in j of keyframe i's pixels and their depth in j (H, W)."""
    fx, fy, cx, cy = intrinsics
    relative = pose_j.between(pose_i).matrix()
    points = relative[:3, :3] @ (pixel_rays(intrinsics, disparity.shape) / disparity.ravel()) \
        + relative[:3, 3:]
    z = points[2]
    uv = np.stack([fx * points[0] / z + cx, fy * points[1] / z + cy], axis=1)
    return uv.reshape(*disparity.shape, 2), z.reshape(disparity.shape)


def make_window(num_keyframes: int, out_edges: int, shape=(48, 64), noise_px: float = 0.0,
                spacing: float = 0.1, seed: int = 0) -> SyntheticWindow:
    """Cameras on a gently curving sideways path facing a surface 1.6-4.4 units away."""
    rng = np.random.default_rng(seed)
    height, width = shape
    intrinsics = (0.8 * width, 0.8 * width, (width - 1) / 2, (height - 1) / 2)
    poses = []
    for k in range(num_keyframes):
        position = np.array([spacing * k, 0.5 * spacing * np.sin(0.7 * k), 0.3 * spacing * np.cos(0.5 * k)])
        rotation = gtsam.Rot3.Expmap(rng.uniform(-1, 1, 3) * np.deg2rad(2.0))
        poses.append(gtsam.Pose3(rotation, position))
    v, u = np.mgrid[0:height, 0:width] / np.array([height, width])[:, None, None]
    disparities = []
    for _ in range(num_keyframes):
        phase = rng.uniform(0, 2 * np.pi, 2)
        depth = 3.0 + 1.0 * np.sin(8.0 * u + phase[0]) * np.cos(5.0 * v + phase[1]) + 0.8 * (v - 0.5)
        disparities.append(1.0 / depth)
    edges = {}
    for i in range(num_keyframes):
        edges[i] = []
        for j in neighbours(i, out_edges, num_keyframes):
            uv, z = project(poses[i], poses[j], disparities[i], intrinsics)
            inside = (z > 0.1) & (uv[..., 0] > 1) & (uv[..., 0] < width - 2) \
                & (uv[..., 1] > 1) & (uv[..., 1] < height - 2)
            weight = rng.uniform(0.5, 1.5, shape) * inside
            target = uv + noise_px * rng.standard_normal(uv.shape)
            edges[i].append(FlowEdge(j, np.where(inside[..., None], target, np.nan), weight))
    return SyntheticWindow(intrinsics, tuple(shape), poses, disparities, edges)


def perturb_pose(pose: gtsam.Pose3, translation: float, rotation_deg: float, rng) -> gtsam.Pose3:
    """`pose * Exp([omega, v])` with |omega| = rotation_deg and |v| = translation in random directions."""
    omega, v = rng.standard_normal(3), rng.standard_normal(3)
    xi = np.concatenate([omega / np.linalg.norm(omega) * np.deg2rad(rotation_deg),
                         v / np.linalg.norm(v) * translation])
    return pose.compose(gtsam.Pose3.Expmap(xi))


def window_graph(window: SyntheticWindow, disparities: list[np.ndarray], formulation: str,
                 priors: dict | None = None, robust=None, fixed_poses=None, depth_key_base: int = 1_000_000):
    """The window's flow (and prior) factors in one formulation: 'smart' (a DenseFlowFactor per keyframe)
    or 'explicit' (build_reference_graph per keyframe, depth chunk keys from `depth_key_base`).

    Returns (graph, depth_values, parts): depth_values holds the explicit depth chunks (empty for smart),
    parts the DenseFlowFactor or ReferenceGraph of each keyframe.
    """
    from .dense_flow import DenseFlowFactor
    from .reference import build_reference_graph

    if formulation not in ("smart", "explicit"):
        raise ValueError(f"formulation must be 'smart' or 'explicit', got {formulation!r}")
    priors = priors or {}
    graph, depth_values, parts = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
    for i, edges in window.edges.items():
        args = (i, edges, window.intrinsics, disparities[i], priors.get(i), robust, fixed_poses)
        if formulation == "smart":
            part = DenseFlowFactor(*args)
            graph.add(part.factor)
        else:
            part = build_reference_graph(*args, first_depth_key=depth_key_base + 10_000 * i)
            graph.push_back(part.graph)
            depth_values.insert(part.initial)
        parts.append(part)
    return graph, depth_values, parts


def gauge_factors(window: SyntheticWindow) -> gtsam.NonlinearFactorGraph:
    """Fix the monocular gauge at the truth: a tight prior on pose 0 and the true distance of poses 0-1."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(0, window.poses[0], gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
    graph.add(gtsam.RangeFactorPose3(0, 1, window.poses[0].range(window.poses[1]),
                                     gtsam.noiseModel.Isotropic.Sigma(1, 1e-3)))
    return graph

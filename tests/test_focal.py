"""The focal-length profile search (fgslam/tracking/focal.py) against graphs whose true focal length is known:
exact flow of a moving camera, the graph told a wrong focal length."""
import math

import numpy as np
import pytest

from factors.synthetic import project
from fgslam.geometry import matrix_to_pose3
from fgslam.graph import Edge, KeyframeGraph
from fgslam.tracking.focal import FocalProfile, estimate_focal, rotation_only_focal
from fgslam.tracking.self_calibration import NARROW, WIDE
from fgslam.tracking.window import WindowOptimizer, WindowSettings

SHAPE = (30, 40)                                       # a 320x240 image's stride-8 grid
TRUE = (26.0, 26.0, 19.5, 14.5)                        # its intrinsics (fx = 0.65 x width)


def _rotation(axis, degrees):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(degrees)
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k


def _path(kind: str, count: int = 8) -> list[np.ndarray]:
    """T_wc of `count` keyframes: `rotation` turns about the centre (pan and tilt, 3 cm of drift), `mixed`
    turns and moves sideways, `forward` drives along the optical axis with no rotation at all."""
    poses = []
    for k in range(count):
        T = np.eye(4)
        if kind == "forward":
            T[:3, 3] = (0.0, 0.0, 0.25 * k)
        else:
            T[:3, :3] = _rotation((0.3, 1.0, 0.1), 2.5 * k) @ _rotation((1.0, 0.0, 0.0), 1.5 * math.sin(k))
            T[:3, 3] = (0.004 * k, 0.0, 0.0) if kind == "rotation" else (0.08 * k, 0.02 * math.sin(k), 0.0)
        poses.append(T)
    return poses


def _graph(kind: str, told_scale: float, seed: int = 0) -> KeyframeGraph:
    """Keyframes of `_path(kind)` looking at a wavy wall 2-5 units away, exact flow along temporal edges
    (two neighbours each way), the graph's intrinsics `told_scale` x the true focal length, every pose but
    keyframe 0's started at identity and every inverse depth at the median, then solved at that focal length."""
    rng = np.random.default_rng(seed)
    poses = _path(kind)
    v, u = np.mgrid[0:SHAPE[0], 0:SHAPE[1]] / np.array(SHAPE)[:, None, None]
    disparities = [1.0 / (3.0 + 1.2 * np.sin(6 * u + p) * np.cos(4 * v - p) + (1.5 * u if kind == "forward" else 0))
                   for p in rng.uniform(0, 6, len(poses))]
    fx, fy, cx, cy = TRUE
    graph = KeyframeGraph((fx * told_scale, fy * told_scale, cx, cy))
    for k, pose in enumerate(poses):
        graph.add_keyframe(image=None, frame=k, timestamp=float(k), pose=np.eye(4) if k else pose,
                           disparity=np.full(SHAPE, float(np.median(disparities[k]))))
    for i in range(len(poses)):
        for j in range(max(0, i - 2), min(len(poses), i + 3)):
            if i == j:
                continue
            uv, z = project(matrix_to_pose3(poses[i]), matrix_to_pose3(poses[j]), disparities[i], TRUE)
            inside = (z > 0.1) & (uv[..., 0] > 0) & (uv[..., 0] < SHAPE[1] - 1) & (uv[..., 1] > 0) \
                & (uv[..., 1] < SHAPE[0] - 1)
            graph.set_edge(Edge(i, j, np.where(inside[..., None], uv, 0.0), inside.astype(np.float64)))
    # the tracker's warm-up at the focal length it was told: the opening graph the search starts from
    WindowOptimizer(SETTINGS).optimize(graph, list(range(len(poses))), {0}, "poses", 15)
    return graph


SETTINGS = WindowSettings(alpha1=0.01, alpha2=1.0, robust=0.5, min_valid_fraction=0.2, max_cost_ratio=10.0)


@pytest.mark.parametrize("kind", ["rotation", "mixed"])
@pytest.mark.parametrize("told", [0.75, 1.3])
def test_the_profile_recovers_the_true_focal_length_of_rotating_footage(kind, told):
    """As tracking/self_calibration.py runs it: a wide search, the graph solved again at its estimate, a narrow one."""
    first = estimate_focal(_graph(kind, told), SETTINGS, iterations=15, bounds=WIDE, step=math.log(1.2))
    assert first.determined, first.reason
    assert first.scale * told == pytest.approx(1.0, rel=0.05)
    told *= first.scale
    second = estimate_focal(_graph(kind, told), SETTINGS, iterations=15, bounds=NARROW[0], step=NARROW[1])
    assert second.determined, second.reason
    assert second.scale * told == pytest.approx(1.0, rel=0.01)
    assert second.uncertainty < 0.05


def test_pure_forward_motion_is_reported_as_not_determining_the_focal_length():
    estimate = estimate_focal(_graph("forward", 0.75), SETTINGS, iterations=15, bounds=WIDE, step=math.log(1.2))
    assert not estimate.determined
    assert "focal" in estimate.reason


@pytest.mark.parametrize("told", [0.6, 1.6])
def test_a_pure_rotation_fit_starts_near_the_true_focal_length(told):
    scale = rotation_only_focal(_graph("rotation", told), WIDE)
    assert scale * told == pytest.approx(1.0, rel=0.02)


def test_the_profile_leaves_the_graph_as_it_was():
    graph = _graph("mixed", 0.8)
    poses, intrinsics = graph.poses.copy(), graph.intrinsics
    profile = FocalProfile(graph, SETTINGS, iterations=5)
    assert profile.cost(math.log(1 / 0.8)) < profile.cost(0.0)     # the true focal length explains the flow better
    assert graph.intrinsics == intrinsics
    np.testing.assert_array_equal(graph.poses, poses)

"""Tracking building blocks on synthetic motion: grid geometry, keyframe selection, edge construction,
motion-only pose refinement."""
import math

import cv2
import numpy as np

from fgslam.flow.dis import DISFlow
from fgslam.geometry import pixel_grid
from fgslam.tracking.geometry import grid_intrinsics, pool_flow, predict_targets, targets_to_image_flow
from fgslam.tracking.graph import Edge, KeyframeGraph, measure_edge, measure_edges
from fgslam.tracking.motion_filter import MotionFilter
from fgslam.tracking.motion_only import refine_pose

K_IMAGE = (160.0, 160.0, 159.5, 119.5)     # a 320x240 camera
K_GRID = grid_intrinsics(K_IMAGE, 8)       # its 40x30 grid


def _pose(t=(0.0, 0.0, 0.0), yaw=0.0, pitch=0.0):
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    R_yaw = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    R_pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    T = np.eye(4)
    T[:3, :3] = R_yaw @ R_pitch
    T[:3, 3] = t
    return T


def _texture(seed=0, size=(240, 320)):
    rng = np.random.default_rng(seed)
    noise = rng.random((size[0] // 8, size[1] // 8, 3)).astype(np.float32)
    return cv2.GaussianBlur(cv2.resize(noise, size[::-1], interpolation=cv2.INTER_CUBIC), (0, 0), 2.0).clip(0, 1)


def test_grid_intrinsics_put_grid_pixels_on_block_centres():
    fx, fy, cx, cy = K_GRID
    assert (fx, fy) == (20.0, 20.0)
    # Image pixel centre 8u + 3.5 and grid pixel u describe the same ray.
    u = 7
    assert math.isclose(((8 * u + 3.5) - K_IMAGE[2]) / K_IMAGE[0], (u - cx) / fx)


def test_pool_flow_averages_blocks_by_confidence():
    flow = np.zeros((16, 24, 2), np.float32)
    flow[...] = (8.0, -4.0)
    confidence = np.ones((16, 24), np.float32)
    flow[:8, :8] = (100.0, 100.0)
    confidence[:8, :8] = 0.0                  # untrusted block: plain mean, zero weight
    flow[8:, 8:16][0, 0] = (80.0, 80.0)        # one outlier pixel with no confidence
    confidence[8:, 8:16][0, 0] = 0.0
    targets, weight = pool_flow(flow, confidence, 8)
    assert targets.shape == (2, 3, 2)
    np.testing.assert_allclose(targets[1, 1], (1 + 1.0, 1 - 0.5))
    np.testing.assert_allclose(weight[1, 1], 63 / 64)
    np.testing.assert_allclose(targets[0, 0], (12.5, 12.5))
    assert weight[0, 0] == 0.0


def test_pool_flow_gives_no_weight_to_flow_at_the_image_border():
    flow = np.zeros((32, 48, 2), np.float32)
    flow[...] = (6.0, 0.0)                     # everything moves 6 px right
    confidence = np.ones((32, 48), np.float32)
    targets, weight = pool_flow(flow, confidence, 8, border=8)
    np.testing.assert_allclose(weight[:, 0], 0.0)        # sources within 8 px of the left edge
    np.testing.assert_allclose(weight[0], 0.0)           # ... and of the top edge
    # Column block 4 (pixels 32..39): targets 38..45, of which x > 39 (= 47 - 8) lie in the border band.
    np.testing.assert_allclose(weight[1, 4], 2 / 8 * 1.0)
    np.testing.assert_allclose(weight[1, 1:4], 1.0)
    np.testing.assert_allclose(targets[1, 1:5] - pixel_grid(4, 6)[1, 1:5], [[0.75, 0.0]] * 4)


def test_predicted_targets_match_a_translation_over_a_plane_and_seed_image_flow():
    disparity = np.full((30, 40), 0.5)               # plane at depth 2
    T_j = _pose(t=(0.2, 0.0, 0.0))
    targets, valid = predict_targets(np.eye(4), T_j, disparity, K_GRID)
    assert valid.all()
    np.testing.assert_allclose(targets - pixel_grid(30, 40), np.broadcast_to([-2.0, 0.0], (30, 40, 2)), atol=1e-12)
    flow = targets_to_image_flow(targets, 8, (320, 240))
    assert flow.shape == (240, 320, 2)
    np.testing.assert_allclose(flow, np.broadcast_to([-16.0, 0.0], (240, 320, 2)), atol=1e-5)


def test_edges_wanted_both_ways_are_measured_as_pairs_and_match_one_way_measurements():
    graph = KeyframeGraph(K_GRID)
    world = _texture(0, (480, 640))
    for k, x in enumerate((0.0, 0.05, 0.1)):        # a fronto-parallel textured plane at depth 2, camera sliding
        shift = int(round(x / 2.0 * K_IMAGE[0]))
        graph.add_keyframe(frame=k, timestamp=float(k), image=world[100:340, 100 + shift:420 + shift],
                           pose=_pose(t=(x, 0.0, 0.0)), disparity=np.full((30, 40), 0.5))
    dis = DISFlow()
    calls = []
    estimate = dis._estimate
    dis._estimate = lambda *a: calls.append(1) or estimate(*a)
    pairs = [(0, 1), (1, 0), (1, 2), (2, 1), (0, 2)]
    edges = measure_edges(graph, dis, pairs)
    assert [(e.i, e.j) for e in edges] == pairs
    assert len(calls) == 2 + 2 + 2          # two pairs at two estimates each, the lone edge with its own check
    for edge in edges:
        alone = measure_edge(graph, dis, edge.i, edge.j)
        inside = alone.weight > 0.5
        assert inside.mean() > 0.5
        np.testing.assert_allclose(edge.target[inside], alone.target[inside], atol=0.05)


def test_motion_filter_selects_keyframes_by_grid_flow_and_skips_black_frames():
    base = _texture(size=(240, 360))
    # Camera panning right 3 image px per frame = 0.375 grid px: threshold 2 grid px -> every 6th frame.
    frames = [np.ascontiguousarray(base[:, 3 * k:3 * k + 320]) for k in range(13)]
    frames[9] = np.zeros_like(frames[9])
    mf = MotionFilter(DISFlow(), stride=8, threshold=2.0, min_confidence=0.2)
    keyframes, reference = [0], frames[0]
    for k in range(1, len(frames)):
        m = mf.measure(reference, frames[k])
        if mf.is_keyframe(m):
            keyframes.append(k)
            reference = frames[k]
        if k == 9:
            assert m.confidence < 0.2 and not mf.is_keyframe(m)
    assert keyframes == [0, 6, 12]


def _graph_on_circle(n=24, radius=0.5):
    """Keyframes on a circle around a scene at depth ~2 that comes back to its start."""
    graph = KeyframeGraph(K_GRID)
    for k in range(n):
        angle = 2 * math.pi * k / n
        pose = _pose(t=(radius * math.sin(angle), 0.0, radius * (1 - math.cos(angle))))
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((240, 320, 3), np.float32), pose=pose,
                           disparity=np.full((30, 40), 0.5))
    return graph


def test_temporal_edges_go_both_ways_within_the_radius():
    graph = _graph_on_circle()
    assert graph.temporal_pairs(5, 2) == [(3, 5), (5, 3), (4, 5), (5, 4)]
    assert graph.temporal_pairs(1, 3) == [(0, 1), (1, 0)]


def test_proximity_edges_find_the_revisit_with_nms_and_a_cap():
    graph = _graph_on_circle()
    new = 23                                            # next to keyframe 0 on the circle
    pairs = graph.proximity_pairs(new, radius=2, max_flow=6.0, nms=2, max_edges=2)
    picked = sorted({i for i, j in pairs if j == new})
    assert 0 in picked and len(picked) <= 2
    assert all(abs(a - b) > 2 for a in picked for b in picked if a != b)
    assert all(k < new - 2 for k in picked)
    assert set(pairs) == {(k, new) for k in picked} | {(new, k) for k in picked}
    # Far-away keyframes (the other side of the circle) predict large flow and are never chosen.
    assert not ({10, 11, 12, 13} & set(picked))
    # An existing edge is not re-added.
    graph.set_edge(Edge(new, 0, np.zeros((30, 40, 2)), np.ones((30, 40))))
    assert 0 not in {i for i, _ in graph.proximity_pairs(new, 2, 6.0, 2, 2)}


def test_parallax_edges_pick_the_longest_overlapping_baseline_not_the_largest_rotation():
    """Older keyframes: small sideways steps, one pure rotation (large flow, no parallax) and one far
    step beyond the flow limit. The picks are the farthest overlapping steps, NMS-separated."""
    graph = KeyframeGraph(K_GRID)
    poses = [_pose(t=(0.01 * k, 0.0, 0.0)) for k in range(8)]      # keyframes 0-7: 0..7 cm sideways
    poses[3] = _pose(yaw=0.15)                                      # keyframe 3: rotated in place
    poses[1] = _pose(t=(1.5, 0.0, 0.0))                             # keyframe 1: too far to overlap
    poses.append(_pose(t=(0.0, 0.0, 0.0)))                          # new keyframe 8 at the origin
    for k, pose in enumerate(poses):
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((240, 320, 3), np.float32), pose=pose,
                           disparity=np.full((30, 40), 0.5))
    assert graph.predicted_parallax(8, 3) < 1e-9 < graph.predicted_flow(8, 3)   # rotation: flow, no parallax
    assert graph.predicted_parallax(8, 5) > graph.predicted_parallax(8, 4) > 0
    pairs = graph.parallax_pairs(8, radius=2, max_flow=6.0, nms=1, max_edges=2)
    picked = sorted({i for i, j in pairs if j == 8})
    assert picked == [2, 5]          # 5 (5 cm) first, then the best beyond NMS of it: 2 (3 is a rotation)
    assert set(pairs) == {(k, 8) for k in picked} | {(8, k) for k in picked}
    # keyframes picked already (as proximity edges) suppress their neighbours too (4); no parallax is never
    # picked, even with free slots (0 sits where the new keyframe is, 3 only rotates)
    again = graph.parallax_pairs(8, radius=2, max_flow=6.0, nms=1, max_edges=3, exclude=(5,))
    assert sorted({i for i, j in again if j == 8}) == [2]


def test_motion_only_refinement_recovers_a_pose_from_exact_flow():
    rng = np.random.default_rng(1)
    disparity = 1.0 / rng.uniform(1.5, 3.0, size=(30, 40))
    T_ref = _pose(t=(0.1, -0.05, 0.0), yaw=0.02)
    T_true = _pose(t=(0.25, 0.0, 0.1), yaw=0.08, pitch=-0.03)
    targets, _ = predict_targets(T_ref, T_true, disparity, K_GRID)
    weight = np.ones((30, 40))
    weight[:5] = 0.0                                       # unobserved rows
    exact = refine_pose(T_ref, disparity, targets, weight, K_GRID, pose_init=T_ref, iterations=30)
    assert exact.converged and exact.rms < 1e-9
    np.testing.assert_allclose(exact.pose, T_true, atol=1e-9)
    targets[10:12] += 30.0                                 # gross outliers: the Cauchy weights mute them
    robust = refine_pose(T_ref, disparity, targets, weight, K_GRID, pose_init=T_ref, iterations=30)
    assert robust.converged
    np.testing.assert_allclose(robust.pose, T_true, atol=1e-3)
    assert robust.inliers == 30 * 40 - 5 * 40 - 2 * 40


def test_motion_only_refinement_fails_soft_without_observations():
    result = refine_pose(np.eye(4), np.ones((30, 40)), np.zeros((30, 40, 2)), np.zeros((30, 40)), K_GRID,
                         pose_init=np.eye(4))
    assert not result.converged
    np.testing.assert_array_equal(result.pose, np.eye(4))


def test_nearest_views_rank_by_view_direction_and_distance_and_bound_the_search():
    graph = _graph_on_circle(n=200, radius=0.5)     # 200 keyframes: the search may not test them all
    near = graph.nearest_views(199, range(0, 197), count=10)
    assert near == sorted(near) and len(near) == 10
    centres = graph.poses[:, :3, 3]                  # one view direction for all: the closest centres win
    closest = np.argsort(np.linalg.norm(centres[:197] - centres[199], axis=1), kind="stable")[:10]
    assert set(near) == set(closest.tolist()) and {0, 196} <= set(near)   # the circle's neighbours, both sides
    assert graph.nearest_views(5, [1, 2, 3]) == [1, 2, 3]         # fewer candidates than the count: all of them
    # A revisit on a long graph is still found, testing 64 views instead of 197.
    pairs = graph.proximity_pairs(199, radius=2, max_flow=6.0, nms=2, max_edges=2)
    assert {i for i, j in pairs if j == 199} & set(range(0, 5))


def test_edge_index_follows_set_and_remove():
    graph = _graph_on_circle(n=5)
    for j in (3, 1, 4):
        graph.set_edge(Edge(0, j, np.zeros((30, 40, 2)), np.ones((30, 40))))
    assert [e.j for e in graph.out_edges(0)] == [1, 3, 4]
    graph.remove_edge(0, 3)
    graph.remove_edge(0, 2)                                        # absent: nothing to do
    assert [e.j for e in graph.out_edges(0)] == [1, 4] and (0, 3) not in graph.edges
    rebuilt = KeyframeGraph(graph.intrinsics, graph.keyframes, dict(graph.edges))
    assert [e.j for e in rebuilt.out_edges(0)] == [1, 4]

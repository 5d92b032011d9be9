"""Multi-view consistency count: exact counts on a plane seen by shifted / wrong-depth neighbours."""
import math

import numpy as np
import pytest
import torch

from fgslam.fusion.consistency import consistency_count, neighbour_indices

H, W = 30, 40
K = (40.0, 40.0, 19.5, 14.5)


def _pose(tx=0.0, ty=0.0, tz=0.0, yaw=0.0):
    c, s = math.cos(yaw), math.sin(yaw)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
    T[:3, 3] = torch.tensor([tx, ty, tz], dtype=torch.float64)
    return T


def _plane(depth=2.0):
    return torch.full((H, W), depth, dtype=torch.float64)


def test_exact_counts_shift_wrong_depth_and_holes():
    depth_i = _plane()
    depth_i[0, 0] = 0.0                       # invalid source pixel never counts
    shifted = _plane()                        # camera 0.1 to the right: pixel u lands at u - 2
    wrong = _plane(2.5)                       # same pose, depth off by 25 %: never agrees
    holed = _plane()
    holed[10, 10] = 0.0                       # invalid neighbour pixel
    holed[20, 5] = 2.01                       # 0.5 % off: inside eta = 1 % of mean depth
    holed[20, 6] = 2.05                       # 2.5 % off: outside
    poses = torch.stack([_pose(tx=0.1), _pose(), _pose()])
    count, n_key = consistency_count(_pose(), depth_i, poses, torch.stack([shifted, wrong, holed]), K, eta=0.01)

    expected = np.zeros((H, W), dtype=np.int64)
    expected[:, 2:] += 1
    expected += 1
    expected[10, 10] -= 1
    expected[20, 6] -= 1
    expected[0, 0] = 0
    assert n_key == 3
    np.testing.assert_array_equal(count.numpy(), expected)


def test_rotated_neighbour_of_a_consistent_scene_agrees_where_visible():
    depth_i = _plane()
    yaw = 0.05
    T_k = _pose(yaw=yaw)
    # Depth the rotated neighbour sees of the same plane z = 2: z_k(u) = 2 / (cos(yaw) - sin(yaw) * x_n).
    u = torch.arange(W, dtype=torch.float64)
    x_n = (u - K[2]) / K[0]
    depth_k = (2.0 / (math.cos(yaw) - math.sin(yaw) * x_n)).expand(H, W).clone()
    count, n_key = consistency_count(_pose(), depth_i, T_k[None], depth_k[None], K)
    # Bilinear interpolation of a smooth depth is accurate to far below 1 %: every visible pixel agrees.
    v = torch.arange(H, dtype=torch.float64)[:, None].expand(H, W)
    X = torch.stack([x_n.expand(H, W) * 2.0, (v - K[3]) / K[1] * 2.0, torch.full((H, W), 2.0, dtype=torch.float64)], -1)
    Xk = X @ T_k[:3, :3]  # R^T X for row vectors
    u_k = K[0] * Xk[..., 0] / Xk[..., 2] + K[2]
    v_k = K[1] * Xk[..., 1] / Xk[..., 2] + K[3]
    visible = ((u_k >= 0) & (u_k <= W - 1) & (v_k >= 0) & (v_k <= H - 1)).numpy()
    assert n_key == 1
    assert 0 < visible.sum() < H * W
    np.testing.assert_array_equal(count.numpy(), visible.astype(np.int64))


def test_no_neighbours_and_bad_shapes():
    count, n_key = consistency_count(_pose(), _plane(), torch.zeros(0, 4, 4), torch.zeros(0, H, W), K)
    assert n_key == 0 and int(count.sum()) == 0
    with pytest.raises(ValueError, match="same size"):
        consistency_count(_pose(), _plane(), _pose()[None], torch.zeros(1, H + 1, W), K)


def test_neighbour_indices_drop_missing():
    assert neighbour_indices(0, 10, [-1, -2, 3, 4]) == [3, 4]
    assert neighbour_indices(9, 10, [-1, -3, 3]) == [8, 6]

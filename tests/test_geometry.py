import gtsam
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fgslam.geometry import (
    Sim3,
    depth_to_points,
    interpolate_pose,
    invert_pose,
    matrix_to_pose3,
    matrix_to_tum,
    pixel_grid,
    pose3_to_matrix,
    project,
    relative_pose,
    rotation_angle_deg,
    transform_points,
    tum_to_matrix,
    unproject,
    unproject_inverse_depth,
)

INTRINSICS = (517.3, 516.5, 318.6, 255.3)


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3))
    return T


def test_tum_round_trip_and_known_quaternion():
    T = random_poses(20)
    assert np.allclose(tum_to_matrix(matrix_to_tum(T)), T, atol=1e-12)
    # 90 degrees about z: q = (0, 0, sin 45, cos 45), scalar last as in TUM files.
    Rz = np.eye(4)
    Rz[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    Rz[:3, 3] = [1, 2, 3]
    assert np.allclose(matrix_to_tum(Rz), [1, 2, 3, 0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    # Unnormalised quaternions are normalised; q and -q give the same pose.
    assert np.allclose(tum_to_matrix([1, 2, 3, 0, 0, 2.0, 2.0]), Rz)
    assert np.allclose(tum_to_matrix([1, 2, 3, 0, 0, -1.0, -1.0]), Rz)


def test_pose3_round_trip_and_orthonormalisation():
    T = random_poses(1)[0]
    pose = matrix_to_pose3(T)
    assert isinstance(pose, gtsam.Pose3)
    assert np.allclose(pose3_to_matrix(pose), T, atol=1e-12)
    # GTSAM's right perturbation acts in the camera frame: T * Exp([w, 0]) keeps the position.
    moved = pose3_to_matrix(pose.retract(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])))
    assert np.allclose(moved[:3, 3], T[:3, 3])
    noisy = T.copy()
    noisy[:3, :3] += 1e-6 * np.random.default_rng(1).normal(size=(3, 3))
    R = pose3_to_matrix(matrix_to_pose3(noisy))[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.allclose(R, T[:3, :3], atol=1e-5)


def test_inverse_relative_and_transform():
    T_a, T_b = random_poses(2, seed=3)
    assert np.allclose(invert_pose(T_a), np.linalg.inv(T_a), atol=1e-12)
    assert np.allclose(invert_pose(random_poses(5)) @ random_poses(5), np.eye(4), atol=1e-12)
    points_b = np.random.default_rng(2).normal(size=(10, 3))
    # T_ab maps points from camera b into camera a.
    via_world = transform_points(invert_pose(T_a), transform_points(T_b, points_b))
    assert np.allclose(transform_points(relative_pose(T_a, T_b), points_b), via_world)
    batched = transform_points(np.stack([T_a, T_b]), np.stack([points_b[0], points_b[1]]))
    assert np.allclose(batched, [transform_points(T_a, points_b[0]), transform_points(T_b, points_b[1])])


def test_interpolation():
    T_a = np.eye(4)
    T_b = np.eye(4)
    T_b[:3, :3] = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    T_b[:3, 3] = [2.0, 0.0, 0.0]
    middle = interpolate_pose(T_a, T_b, 0.25)
    assert np.allclose(middle[:3, 3], [0.5, 0, 0])
    assert rotation_angle_deg(middle[:3, :3]) == pytest.approx(10.0)
    assert np.allclose(interpolate_pose(T_a, T_b, 1.0), T_b)


def test_sim3_algebra():
    rng = np.random.default_rng(4)
    S1 = Sim3(Rotation.random(random_state=1).as_matrix(), rng.normal(size=3), 2.5)
    S2 = Sim3(Rotation.random(random_state=2).as_matrix(), rng.normal(size=3), 0.3)
    points = rng.normal(size=(7, 3))
    homogeneous = np.c_[points, np.ones(7)]
    assert np.allclose(S1.apply_points(points), (homogeneous @ S1.matrix.T)[:, :3])
    assert np.allclose((S1 @ S2).apply_points(points), S1.apply_points(S2.apply_points(points)))
    assert np.allclose((S1 @ S2).matrix, S1.matrix @ S2.matrix)
    assert np.allclose((S1 @ S1.inverse()).matrix, np.eye(4), atol=1e-12)
    back = Sim3.from_matrix(S1.matrix)
    assert back.scale == pytest.approx(2.5) and np.allclose(back.matrix, S1.matrix)
    poses = random_poses(6)
    moved = S1.apply_poses(poses)
    assert np.allclose(moved[:, :3, 3], S1.apply_points(poses[:, :3, 3]))
    # Poses stay rigid, and relative rotations are unchanged by a similarity.
    assert np.allclose(moved[:, :3, :3].swapaxes(1, 2) @ moved[:, :3, :3], np.eye(3), atol=1e-12)
    assert np.allclose(relative_pose(moved[0], moved[1])[:3, :3], relative_pose(poses[0], poses[1])[:3, :3])
    with pytest.raises(ValueError):
        Sim3.from_matrix(-np.eye(4))


def test_projection_round_trip_numpy():
    rng = np.random.default_rng(5)
    points = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(0.5, 4, 50)]
    pixels, depth = project(points, INTRINSICS)
    assert np.allclose(depth, points[:, 2])
    assert np.allclose(unproject(pixels, depth, INTRINSICS), points)
    assert np.allclose(unproject_inverse_depth(pixels, 1.0 / depth, INTRINSICS), points)
    # The principal point is where the optical axis lands.
    assert np.allclose(project(np.array([0.0, 0.0, 2.0]), INTRINSICS)[0], INTRINSICS[2:])


def test_depth_to_points_uses_pixel_centres():
    depth = np.full((4, 5), 2.0)
    grid = pixel_grid(4, 5)
    assert grid.shape == (4, 5, 2) and tuple(grid[3, 4]) == (4.0, 3.0)
    points = depth_to_points(depth, (2.0, 2.0, 2.0, 1.0))
    assert np.allclose(points[1, 2], [0.0, 0.0, 2.0])
    assert np.allclose(project(points, (2.0, 2.0, 2.0, 1.0))[0], grid)


def test_torch_matches_numpy_and_differentiates():
    rng = np.random.default_rng(6)
    points = np.c_[rng.uniform(-1, 1, (30, 2)), rng.uniform(0.5, 4, 30)]
    pixels_np, _ = project(points, INTRINSICS)
    points_t = torch.tensor(points, dtype=torch.float64, requires_grad=True)
    intrinsics_t = torch.tensor(INTRINSICS, dtype=torch.float64, requires_grad=True)
    pixels_t, depth_t = project(points_t, intrinsics_t)
    assert np.allclose(pixels_t.detach().numpy(), pixels_np)
    back = unproject_inverse_depth(pixels_t, 1.0 / depth_t, intrinsics_t)
    assert torch.allclose(back, points_t)
    T = torch.tensor(random_poses(1, seed=7)[0])
    assert np.allclose(
        transform_points(T, points_t).detach().numpy(), transform_points(T.numpy(), points)
    )
    assert torch.allclose(invert_pose(T), torch.linalg.inv(T))
    grid_t = pixel_grid(3, 4, like=points_t)
    assert grid_t.dtype == torch.float64 and np.allclose(grid_t.numpy(), pixel_grid(3, 4))
    # Autograd Jacobian d u / d X of one point against the analytic one (fx / z, 0, -fx x / z^2).
    pixels_t[0, 0].backward()
    x, _, z = points[0]
    assert np.allclose(points_t.grad[0].numpy(), [INTRINSICS[0] / z, 0.0, -INTRINSICS[0] * x / z**2])
    assert intrinsics_t.grad[0].item() == pytest.approx(x / z)

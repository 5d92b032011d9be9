"""Two-view motion from grid flow: rotation, direction of travel and inverse depths from the essential matrix."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgslam.geometry import pixel_grid, project, unproject_inverse_depth
from fgslam.tracking.two_view import triangulate_inverse_depth, two_view_motion

INTRINSICS = (46.0, 46.0, 39.5, 11.5)      # an 80x24 grid: a 640x192 image at stride 8
SHAPE = (24, 80)


def _scene(seed=0):
    """Random inverse depths (0.02-0.5: 2-50 m) and a forward step of 1.2 with a small turn."""
    rng = np.random.default_rng(seed)
    disparity = rng.uniform(0.02, 0.5, SHAPE)
    new_in_ref = np.eye(4)
    new_in_ref[:3, :3] = Rotation.from_rotvec([0.004, -0.012, 0.002]).as_matrix()
    new_in_ref[:3, 3] = [0.05, -0.02, 1.2]
    return disparity, new_in_ref


def _targets(disparity, new_in_ref):
    points = unproject_inverse_depth(pixel_grid(*SHAPE), disparity, INTRINSICS)
    ref_to_new = np.linalg.inv(new_in_ref)
    targets, z = project(points @ ref_to_new[:3, :3].T + ref_to_new[:3, 3], INTRINSICS)
    return targets, z


def test_forward_step_is_recovered_with_its_direction_rotation_and_depth_scale():
    disparity, new_in_ref = _scene()
    targets, z = _targets(disparity, new_in_ref)
    weight = (z > 0.5).astype(float)
    result = two_view_motion(targets, weight, INTRINSICS)
    assert result is not None and result.inliers > 0.95
    truth = new_in_ref[:3, 3] / np.linalg.norm(new_in_ref[:3, 3])
    assert np.degrees(np.arccos(np.clip(result.pose[:3, 3] @ truth, -1, 1))) < 0.5
    angle = Rotation.from_matrix(result.pose[:3, :3].T @ new_in_ref[:3, :3]).magnitude()
    assert np.degrees(angle) < 0.05
    # unit baseline: inverse depths are the true ones times the true step length
    expected = np.median((disparity * np.linalg.norm(new_in_ref[:3, 3]))[weight > 0])
    assert result.median_disparity == pytest.approx(expected, rel=0.02)


def test_triangulation_inverts_the_projection():
    disparity, new_in_ref = _scene(1)
    targets, _ = _targets(disparity, new_in_ref)
    fx, fy, cx, cy = INTRINSICS
    src = pixel_grid(*SHAPE).reshape(-1, 2)
    dst = targets.reshape(-1, 2)

    def rays(p):
        return np.column_stack([(p[:, 0] - cx) / fx, (p[:, 1] - cy) / fy, np.ones(len(p))])
    ref_to_new = np.linalg.inv(new_in_ref)
    solved = triangulate_inverse_depth(rays(src), rays(dst), ref_to_new[:3, :3], ref_to_new[:3, 3])
    np.testing.assert_allclose(solved, disparity.ravel(), rtol=1e-6)


def test_no_motion_without_enough_trusted_pixels():
    disparity, new_in_ref = _scene()
    targets, _ = _targets(disparity, new_in_ref)
    assert two_view_motion(targets, np.zeros(SHAPE), INTRINSICS) is None

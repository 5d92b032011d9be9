import cv2
import numpy as np
import open3d as o3d
import pytest

from fgslam.data import dataset_info, open_dataset, read_tum_trajectory, synth
from fgslam.geometry import depth_to_points, project, relative_pose, rotation_angle_deg, transform_points


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return synth.generate(tmp_path_factory.mktemp("synth") / "scene", frames=16, size=(160, 120), seed=3)


def warp(ds, i, j):
    """Frame i's pixels carried into frame j by GT depth and poses: (depth i->j, depth j, colour i, colour j)."""
    a, b = ds[i], ds[j]
    K = ds.camera.intrinsics
    valid = a.depth > 0
    points = transform_points(relative_pose(b.pose, a.pose), depth_to_points(a.depth.astype(np.float64), K)[valid])
    pixels, z = project(points, K)
    h, w = b.depth.shape
    inside = (z > 0) & np.all((pixels >= 0) & (pixels <= [w - 1, h - 1]), axis=1)
    map_u, map_v = (pixels[inside, None, k].astype(np.float32) for k in (0, 1))

    def bilinear(image):
        return cv2.remap(image, map_u, map_v, cv2.INTER_LINEAR)[:, 0]

    return z[inside], bilinear(b.depth), a.image[valid][inside], bilinear(b.image)


def test_dataset_reads_back_with_gt(scene_dir):
    ds = open_dataset(scene_dir, size=None)
    info = dataset_info(ds)
    assert info["kind"] == "synthetic" and info["frames"] == 16 and info["image_size"] == [160, 120]
    assert info["frames_with_gt_pose"] == 16 and info["frames_with_gt_depth"] == 16
    assert ds.camera.intrinsics == synth.default_intrinsics(160, 120)
    assert np.allclose(ds.gt_poses(), synth.camera_path(16), atol=1e-6)
    _, poses = read_tum_trajectory(scene_dir / "groundtruth.txt")
    assert np.allclose(poses, synth.camera_path(16), atol=1e-6)
    frame = ds[0]
    assert np.all(frame.depth > 0.3) and frame.depth.max() < 8.0  # closed room: every pixel hits
    # Textured everywhere: local contrast in every 16x16 block of the image.
    grey = frame.image.mean(axis=2)
    blocks = grey[:112, :160].reshape(7, 16, 10, 16).std(axis=(1, 3))
    assert blocks.min() > 0.02


def test_depth_and_colour_consistent_between_frames(scene_dir):
    ds = open_dataset(scene_dir, size=None)
    z_warped, z_target, colour_source, colour_target = warp(ds, 2, 6)
    relative = np.abs(z_target - z_warped) / z_warped
    visible = relative < 0.01  # not occluded in the target view
    assert np.median(relative) < 5e-4 and visible.mean() > 0.75
    assert len(z_warped) > 0.7 * 160 * 120
    photometric = np.abs(colour_source[visible] - colour_target[visible]).mean(axis=1)
    assert np.median(photometric) < 0.03
    # The same check with a wrong pose (another frame's) must fail: the test can tell.
    shuffled = np.abs(colour_source - ds[12].image.reshape(-1, 3)[: len(colour_source)]).mean(axis=1)
    assert np.median(shuffled) > 3 * np.median(photometric)


def test_depth_lies_on_mesh(scene_dir):
    ds = open_dataset(scene_dir, size=None)
    frame = ds[5]
    mesh = o3d.io.read_triangle_mesh(str(scene_dir / "mesh.ply"))
    assert len(mesh.triangles) > 1000 and mesh.has_vertex_colors()
    raycaster = o3d.t.geometry.RaycastingScene()
    raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    points = transform_points(frame.pose, depth_to_points(frame.depth.astype(np.float64), ds.camera.intrinsics))
    distance = raycaster.compute_distance(o3d.core.Tensor(points.reshape(-1, 3).astype(np.float32))).numpy()
    assert np.percentile(distance, 99) < 0.002  # depth PNG quantisation is 0.2 mm


def test_deterministic_per_seed(tmp_path):
    first = synth.generate(tmp_path / "a", frames=3, size=(48, 36), seed=1)
    second = synth.generate(tmp_path / "b", frames=3, size=(48, 36), seed=1)
    other = synth.generate(tmp_path / "c", frames=3, size=(48, 36), seed=2)
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert len(files) == 3 * 2 + 5
    assert sorted(p.relative_to(second) for p in second.rglob("*") if p.is_file()) == files
    for name in files:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    image = next(name for name in files if name.parts[0] == "rgb")
    assert (first / image).read_bytes() != (other / image).read_bytes()  # the seed changes the scene


def _pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation distance and rotation angle (degrees) between poses (broadcast over leading axes)."""
    T_ab = relative_pose(np.asarray(T_a, np.float64), np.asarray(T_b, np.float64))
    return np.linalg.norm(T_ab[..., :3, 3], axis=-1), rotation_angle_deg(T_ab[..., :3, :3])


def test_camera_path_moves_and_loops():
    open_path = synth.camera_path(120)
    translation, rotation = _pose_distance(open_path[0], open_path)
    assert 1.0 <= translation.max() <= 2.0 and rotation.max() > 30.0
    step, turn = _pose_distance(open_path[:-1], open_path[1:])
    assert step.max() < 0.05 and turn.max() < 2.0  # smooth: small per-frame motion
    loop = synth.camera_path(120, loop=True)
    assert np.allclose(loop[0], loop[-1])
    translation, rotation = _pose_distance(loop[0], loop)
    assert translation.max() > 1.0 and rotation.max() > 30.0
    assert np.allclose(open_path[:, :3, :3].swapaxes(1, 2) @ open_path[:, :3, :3], np.eye(3), atol=1e-12)
    # Cameras look into the room the OpenCV way: z forward and level-ish, y pointing down.
    assert np.all(open_path[:, 2, 1] < -0.9)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="frames"):
        synth.generate(tmp_path / "x", frames=1)
    with pytest.raises(ValueError, match="size"):
        synth.generate(tmp_path / "x", size=(4, 4))

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
from conftest import REPLICA, needs_replica, tum_sources

from fgslam.config import load_config
from fgslam.data import (
    Camera,
    DatasetError,
    Distortion,
    Preprocessor,
    dataset_from_config,
    dataset_info,
    open_dataset,
    parse_frame_range,
    read_tum_trajectory,
    write_tum_trajectory,
)
from fgslam.data.base import budget_size
from fgslam.data.tum import associate, lookup_poses
from fgslam.geometry import depth_to_points, project, relative_pose, transform_points
from fgslam.pixels import from_pixels, to_pixels

FR1 = Camera(517.3, 516.5, 318.6, 255.3, 640, 480)
FR1_DISTORTION = np.array([0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
FR1_LENS = Distortion("pinhole", FR1_DISTORTION)


def reprojection_agreement(ds, i, j):
    """Median relative depth disagreement of frame i's GT depth warped into frame j with GT poses."""
    a, b = ds[i], ds[j]
    K = ds.camera.intrinsics
    valid = a.depth > 0
    points_b = transform_points(relative_pose(b.pose, a.pose), depth_to_points(a.depth.astype(np.float64), K)[valid])
    pixels, z = project(points_b, K)
    u, v = np.round(pixels).astype(int).T
    inside = (z > 0) & (u >= 0) & (u < b.depth.shape[1]) & (v >= 0) & (v < b.depth.shape[0])
    target = b.depth[v[inside], u[inside]]
    seen = target > 0
    return np.median(np.abs(target[seen] - z[inside][seen]) / z[inside][seen])


def write_image(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def make_tum(root: Path, frames=3, with_depth=True, camera_yaml=True) -> Path:
    rng = np.random.default_rng(0)
    root.mkdir(parents=True)
    rgb_lines, depth_lines, gt_lines = [], [], []
    for k in range(frames):
        t = 10.0 + k / 30
        write_image(root / "rgb" / f"{t:.6f}.jpg", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.jpg\n")
        if with_depth:
            (root / "depth").mkdir(exist_ok=True)
            cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), np.full((24, 32), 5000 * (1 + k), np.uint16))
            depth_lines.append(f"{t + 0.004:.6f} depth/{t:.6f}.png\n")
        gt_lines.append(f"{t - 0.001:.4f} {k} 0 0 0 0 0 1\n{t + 0.009:.4f} {k + 0.1} 0 0 0 0 0 1\n")
    (root / "rgb.txt").write_text("# timestamp filename\n" + "".join(rgb_lines))
    if with_depth:
        (root / "depth.txt").write_text("".join(depth_lines))
    (root / "groundtruth.txt").write_text("".join(gt_lines))
    if camera_yaml:
        (root / "camera.yaml").write_text("fx: 30\nfy: 31\ncx: 15.5\ncy: 11.5\nwidth: 32\nheight: 24\n")
    return root


def assert_one_line_error(error: pytest.ExceptionInfo, *needles: str) -> None:
    message = str(error.value)
    assert "\n" not in message and message
    for needle in needles:
        assert needle in message, message


# ---------------------------------------------------------------------------------------------- TUM


# static baseline: 0.0443 m on frames 0-199, 0.0070 m on the committed frames 0-7
@pytest.mark.parametrize("tum, frames, static_m", tum_sources((8, 0.0070), (200, 0.0443)))
def test_tum_shared_frames_all_associated(tum, frames, static_m):
    ds = open_dataset(tum, size=[320, 240])
    info = dataset_info(ds)
    assert info["kind"] == "tum" and info["frames"] == frames and info["image_size"] == [320, 240]
    assert info["frames_with_gt_pose"] == frames and info["frames_with_gt_depth"] == frames
    assert info["has_gt_pose"] and info["has_gt_depth"]
    frame = ds[0]
    assert frame.image.shape == (240, 320, 3) and frame.image.dtype == np.float32
    assert 0.0 <= frame.image.min() and frame.image.max() <= 1.0
    assert frame.depth.shape == (240, 320) and 0.3 < np.median(frame.depth[frame.depth > 0]) < 5.0
    gt_times, gt_poses = read_tum_trajectory(tum / "groundtruth.txt")
    # Each frame's pose sits between GT samples no more than 0.02 s away.
    nearest = np.abs(gt_times[None, :] - ds.timestamps[:, None]).min(axis=1)
    assert nearest.max() < 0.02
    # The motionless-camera baseline of the issue (positions' RMS about their centroid).
    centres = ds.gt_poses()[:, :3, 3]
    assert np.sqrt(np.mean(np.sum((centres - centres.mean(0)) ** 2, axis=1))) == pytest.approx(static_m, abs=2e-4)
    # Undistorted, resized GT depth reprojects consistently with the GT poses (pose convention T_wc).
    assert reprojection_agreement(ds, 0, 3) < 0.02


def test_tum_association_is_greedy_closest_first():
    first = np.array([0.0, 0.012, 0.100, 0.500])
    second = np.array([0.011, 0.095, 0.600])
    # 0.012 is closer to 0.011 than 0.0 is, so it wins; 0.5 has nothing within 0.02 s.
    assert associate(first, second) == {1: 0, 2: 1}


def test_tum_pose_lookup_interpolates_within_tolerance():
    gt_times = np.array([0.0, 0.01, 0.5])
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, 1.0, 5.0]
    found = lookup_poses(np.array([0.004, 0.025, 0.2, 0.49]), gt_times, poses)
    assert found[0][0, 3] == pytest.approx(0.4)  # interpolated
    assert found[1][0, 3] == pytest.approx(1.0)  # nearest: the next sample is 0.475 s away
    assert found[2] is None
    assert found[3][0, 3] == pytest.approx(5.0)


def test_tum_fixture_camera_yaml_wins_and_options(tmp_path):
    root = make_tum(tmp_path / "rgbd_dataset_freiburg1_tiny")
    ds = open_dataset(root, size=None)
    assert ds.kind == "tum" and ds.native_camera == Camera(30, 31, 15.5, 11.5, 32, 24) and ds.distortion is None
    assert [f.depth.mean() for f in ds] == pytest.approx([1.0, 2.0, 3.0])
    # Frame 1 at 10.033333 s lies between GT samples 10.0323 (x = 1) and 10.0423 (x = 1.1).
    assert ds[1].pose[0, 3] == pytest.approx(1.0 + 0.1 * (10.033333 - 10.0323) / 0.01)
    override = open_dataset(root, size=None, intrinsics=[40, 40, 16, 12], depth_scale=2500)
    assert override.camera.intrinsics == (40, 40, 16, 12) and override[0].depth.mean() == pytest.approx(2.0)
    (root / "camera.yaml").unlink()
    table = open_dataset(root, size=None)  # the freiburg1 table, scaled to the 32x24 images
    assert table.native_camera.fx == pytest.approx(517.3 / 20) and table.distortion is not None


def test_tum_without_depth_keeps_all_frames(tmp_path):
    ds = open_dataset(make_tum(tmp_path / "seq", with_depth=False), size=[16, 12])
    assert len(ds) == 3 and not ds.has_gt_depth and ds[2].depth is None and ds.has_gt_pose
    assert ds[0].image.shape == (12, 16, 3)


def test_loading_is_lazy(tmp_path):
    root = make_tum(tmp_path / "seq")
    ds = open_dataset(root)
    for path in (root / "rgb").iterdir():
        if path.name.startswith("10.066"):
            path.unlink()
    assert ds[1].image.shape[2] == 3  # frames still on disk load; the deleted one fails on access only
    with pytest.raises(DatasetError) as error:
        ds[2]
    assert_one_line_error(error, "10.066")


# ------------------------------------------------------------------------------------ preprocessing


def blob_image(centres: np.ndarray, width: int, height: int, sigma: float = 2.5) -> np.ndarray:
    v, u = np.mgrid[0:height, 0:width]
    image = np.zeros((height, width))
    for cu, cv in centres:
        image += np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma**2))
    return np.repeat(np.clip(image * 255, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def centroids(image: np.ndarray, guesses: np.ndarray, radius: int) -> np.ndarray:
    out = []
    for gu, gv in np.round(guesses).astype(int):
        window = image[gv - radius : gv + radius + 1, gu - radius : gu + radius + 1]
        v, u = np.mgrid[gv - radius : gv + radius + 1, gu - radius : gu + radius + 1]
        out.append([np.sum(u * window) / window.sum(), np.sum(v * window) / window.sum()])
    return np.array(out)


@pytest.mark.parametrize("size", [(320, 240), (512, 384), (200, 200), (300, 120)])
def test_preprocessing_keeps_projection_consistent(size):
    """A 3D point drawn into the distorted native image lands where the final camera projects it."""
    grid = np.stack(np.meshgrid(np.linspace(-0.25, 0.25, 4), np.linspace(-0.15, 0.15, 3)), -1).reshape(-1, 2)
    points = np.c_[grid, np.ones(len(grid))] * 2.0
    distorted, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), FR1.K, FR1_DISTORTION)
    native = blob_image(distorted.reshape(-1, 2), 640, 480)
    pre = Preprocessor(FR1, FR1_LENS, size)
    out = pre.image(native)[..., 0]
    assert out.shape == (size[1], size[0]) and (pre.camera.width, pre.camera.height) == size
    expected, _ = project(points, pre.camera.intrinsics)
    inside = np.all((expected > 8) & (expected < np.array(size) - 9), axis=1)
    assert inside.sum() >= 6
    measured = centroids(out, expected[inside], radius=6)
    assert np.abs(measured - expected[inside]).max() < 0.08  # a half-pixel convention slip is 0.25
    # The stride-8 grid: 8x8 average pooling matches Camera.scaled(1/8, 1/8).
    if size == (512, 384):
        pooled = cv2.resize(out, (64, 48), interpolation=cv2.INTER_AREA)
        grid_uv, _ = project(points, pre.camera.scaled(1 / 8, 1 / 8).intrinsics)
        assert np.abs(centroids(pooled, grid_uv, radius=2) - grid_uv).max() < 0.1


def test_preprocessed_frames_are_8_bit_values_that_to_pixels_keeps_exactly():
    """What a keyframe keeps in 8 bits gives the loader's float image back bit for bit (resized and
    undistorted ones included); a resampled float image comes back within half a grey level."""
    native = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for size in ((320, 240), (300, 120)):
        out = Preprocessor(FR1, FR1_LENS, size).image(native)
        np.testing.assert_array_equal(from_pixels(to_pixels(out)), out)
    resampled = np.random.default_rng(1).random((24, 32, 3), dtype=np.float32)
    assert np.abs(from_pixels(to_pixels(resampled)) - resampled).max() <= 0.5 / 255 + 1e-7
    assert to_pixels(np.array([-0.1, 1.2])).tolist() == [0, 255]


def test_undistortion_leaves_no_black_border():
    out = Preprocessor(FR1, FR1_LENS, None).image(np.full((480, 640, 3), 200, np.uint8))
    assert out.min() > 0.7


def test_depth_preprocessing_never_blends():
    depth = np.zeros((480, 640), np.float32)
    depth[:, 320:] = 2.0
    out = Preprocessor(FR1, FR1_LENS, (320, 240)).depth(depth)
    assert set(np.unique(out)) <= {0.0, 2.0}


FISHEYE = Camera(140.0, 138.0, 161.3, 118.2, 320, 240)        # 65 degrees to the left and right border
FISHEYE_K = [0.03, -0.01, 0.004, -0.001]


def texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth scene on the plane z = 1: the grey level of the ray through (x, y, 1)."""
    return 0.5 + 0.25 * np.sin(4 * x + 1) * np.cos(3.5 * y) + 0.15 * np.sin(2.5 * (x - y))


def pinhole_view(camera: Camera) -> np.ndarray:
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    return texture((u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy)


def fisheye_frame() -> np.ndarray:
    """The texture as the fisheye sees it: each pixel's ray through cv2.fisheye's own model, 8-bit RGB."""
    v, u = np.mgrid[0:240, 0:320].astype(np.float64)
    rays = cv2.fisheye.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), FISHEYE.K, np.array(FISHEYE_K))
    grey = np.round(texture(*rays.reshape(240, 320, 2).transpose(2, 0, 1)) * 255).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def test_a_fisheye_frame_is_undistorted_to_the_pinhole_view_of_its_scene():
    native = fisheye_frame()
    pre = Preprocessor(FISHEYE, Distortion("fisheye", np.array(FISHEYE_K)), None)
    assert (pre.camera.cx, pre.camera.cy) == (FISHEYE.cx, FISHEYE.cy) and pre.camera.fx < FISHEYE.fx
    undistorted = pre.image(native)[..., 0]
    assert np.abs(undistorted - pinhole_view(pre.camera)).mean() < 0.004          # 1 grey level
    raw = Preprocessor(FISHEYE, None, None).image(native)[..., 0]                   # read as if it were a pinhole
    assert np.abs(raw - pinhole_view(FISHEYE)).mean() > 0.05
    # every pixel sees the native image, and the view is the widest that does: its border touches the native's
    assert pre.image(np.full((240, 320, 3), 200, np.uint8)).min() > 0.78
    wider = dataclasses.replace(pre.camera, fx=pre.camera.fx * 0.98, fy=pre.camera.fy * 0.98)
    corners = np.array([[0.0, 0.0], [319, 0], [0, 239], [319, 239], [0, 118.2], [319, 118.2], [161.3, 0],
                        [161.3, 239]])
    rays = (corners - [wider.cx, wider.cy]) / [wider.fx, wider.fy]
    seen = cv2.fisheye.distortPoints(rays.reshape(-1, 1, 2), FISHEYE.K, np.array(FISHEYE_K)).reshape(-1, 2)
    assert not np.all((seen >= 0) & (seen <= [319, 239]))


def test_a_fisheye_from_camera_yaml_or_the_config_and_wrong_coefficient_counts(tmp_path):
    folder = tmp_path / "fisheye"
    write_image(folder / "000000.png", fisheye_frame())
    (folder / "camera.yaml").write_text(f"fx: 140\nfy: 138\ncx: 161.3\ncy: 118.2\nwidth: 320\nheight: 240\n"
                                        f"model: fisheye\ndistortion: {FISHEYE_K}\n")
    from_yaml = open_dataset(folder, size=None)
    assert from_yaml.distortion.model == "fisheye" and from_yaml.distortion.coefficients.tolist() == FISHEYE_K
    assert np.abs(from_yaml[0].image[..., 0] - pinhole_view(from_yaml.camera)).mean() < 0.004
    (folder / "camera.yaml").unlink()
    cfg = load_config("folder", [f"data.path={folder}", "data.intrinsics=[140, 138, 161.3, 118.2]", "data.size=null",
                                 "data.pixels=null", "data.camera_model=fisheye", f"data.distortion={FISHEYE_K}"])
    from_config = dataset_from_config(cfg)
    assert from_config.camera == from_yaml.camera
    np.testing.assert_array_equal(from_config[0].image, from_yaml[0].image)
    zero = open_dataset(folder, intrinsics=[140, 138, 161.3, 118.2], camera_model="fisheye", distortion=[0, 0, 0, 0])
    assert zero.distortion is not None                       # the equidistant projection is no pinhole

    with pytest.raises(DatasetError) as error:
        open_dataset(folder, intrinsics=[140, 138, 161.3, 118.2], camera_model="fisheye", distortion=FISHEYE_K + [0])
    assert_one_line_error(error, "data.distortion", "expected 4 fisheye coefficients [k1, k2, k3, k4], got 5")
    with pytest.raises(DatasetError) as error:
        open_dataset(folder, intrinsics=[140, 138, 161.3, 118.2], camera_model="fisheye")
    assert_one_line_error(error, "data.distortion is not set", "[k1, k2, k3, k4]")
    (folder / "camera.yaml").write_text("fx: 140\nfy: 138\ncx: 161.3\ncy: 118.2\nwidth: 320\nheight: 240\n"
                                        "model: fisheye\ndistortion: [0.03, -0.01, 0.004]\n")
    with pytest.raises(DatasetError) as error:
        open_dataset(folder)
    assert_one_line_error(error, f"{folder / 'camera.yaml'}: distortion", "expected 4 fisheye coefficients")
    (folder / "camera.yaml").write_text("fx: 140\nfy: 138\ncx: 161.3\ncy: 118.2\nwidth: 320\nheight: 240\n"
                                        "model: omni\n")
    with pytest.raises(DatasetError) as error:
        open_dataset(folder)
    assert_one_line_error(error, f"{folder / 'camera.yaml'}: model", "pinhole or fisheye")


def test_frame_ranges():
    assert list(parse_frame_range("10:20:2", 100, "x")) == [10, 12, 14, 16, 18]
    assert list(parse_frame_range(":3", 100, "x")) == [0, 1, 2]
    assert list(parse_frame_range("98:", 100, "x")) == [98, 99]
    assert len(parse_frame_range(None, 7, "x")) == 7
    for bad in ("5:5", "200:300", "abc", "1:2:0", "-3:", "1", 620):
        with pytest.raises(DatasetError) as error:
            parse_frame_range(bad, 100, "seq")
        assert_one_line_error(error, "data.frames")


@pytest.mark.parametrize("tum, spec, picked", tum_sources(("1:7:3", [1, 4]), ("10:20:5", [10, 15])))
def test_frame_selection_on_dataset(tum, spec, picked):
    ds = open_dataset(tum, frames=spec)
    full = open_dataset(tum)
    assert len(ds) == 2 and np.allclose(ds.timestamps, full.timestamps[picked])
    assert ds[1].index == 1 and np.allclose(ds[1].pose, full[picked[1]].pose)
    assert np.allclose(ds.gt_poses(), full.gt_poses()[picked])


# ------------------------------------------------------------------------------------ other readers


@needs_replica
def test_replica_shared_frames():
    ds = open_dataset(REPLICA, size=None)
    info = dataset_info(ds)
    assert info["kind"] == "replica" and info["frames"] == 4 and info["frames_with_gt_pose"] == 4
    assert info["image_size"] == [1200, 680] and info["intrinsics"] == [600.0, 600.0, 599.5, 339.5]
    trajectory = np.loadtxt(REPLICA / "traj.txt").reshape(-1, 4, 4)
    assert np.allclose(ds.gt_poses(), trajectory)
    frame = ds[2]
    assert frame.image.shape == (680, 1200, 3) and frame.depth.shape == (680, 1200)
    assert reprojection_agreement(ds, 0, 3) < 0.005
    # Depth (scale 6553.5) unprojected with the poses lies on the GT mesh.
    mesh = o3d.io.read_triangle_mesh(str(ds.gt_mesh))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    points = transform_points(frame.pose, depth_to_points(frame.depth.astype(np.float64),
                                                          ds.camera.intrinsics)[frame.depth > 0][::97])
    distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    assert np.median(distance) < 0.005
    resized = open_dataset(REPLICA, size=[512, 384])
    assert resized[0].image.shape == (384, 512, 3) and resized.camera.fx == pytest.approx(600 * 678 / 1200)
    assert resized.camera.fy == pytest.approx(600 * 384 / 680)  # 1200x680 -> 678x384 -> crop 512


def make_scannet(root: Path) -> Path:
    rng = np.random.default_rng(1)
    for n in range(3):
        write_image(root / "color" / f"{n}.jpg", rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
        (root / "depth").mkdir(exist_ok=True)
        cv2.imwrite(str(root / "depth" / f"{n}.png"), np.full((30, 40), 1000 * (n + 1), np.uint16))
        (root / "pose").mkdir(exist_ok=True)
        pose = np.eye(4) if n != 1 else np.full((4, 4), -np.inf)
        pose[0, 3] = n if n != 1 else -np.inf
        np.savetxt(root / "pose" / f"{n}.txt", pose)
    (root / "intrinsic").mkdir()
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt",
               [[80, 0, 39.5, 0], [0, 80, 29.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    return root


def test_scannet_reader(tmp_path):
    ds = open_dataset(make_scannet(tmp_path / "scene0000_00"), size=None)
    assert ds.kind == "scannet" and len(ds) == 3
    assert ds.camera == Camera(40, 40, 19.5, 14.5, 40, 30)  # colour intrinsics at the depth size
    assert ds[0].image.shape == (30, 40, 3) and ds[2].depth.mean() == pytest.approx(3.0)
    assert ds[1].pose is None and ds[2].pose[0, 3] == 2.0 and ds.frames_with_gt_pose == 2
    assert np.isnan(ds.gt_poses()[1]).all()


def test_image_folder_reader(tmp_path):
    for n in (1, 2, 10):  # natural order: 2 before 10
        write_image(tmp_path / f"img{n}.png", np.full((20, 30, 3), n * 20, np.uint8))
    (tmp_path / "camera.yaml").write_text("fx: 25\nfy: 25\ncx: 14.5\ncy: 9.5\nwidth: 30\nheight: 20\n")
    ds = open_dataset(tmp_path, size=None)
    assert ds.kind == "folder" and len(ds) == 3 and not ds.has_gt_pose and ds.gt_poses() is None
    assert [round(float(f.image.mean()) * 255) for f in ds] == [20, 40, 200]
    assert ds.camera.fx == 25 and dataset_info(ds)["frames_with_gt_pose"] == 0


def test_image_folder_groundtruth_is_matched_by_frame_number(tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()
    for n in range(4):
        write_image(folder / f"{n:06d}.png", np.full((20, 30, 3), 50, np.uint8))
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 2, 3] = [0.0, 1.2, 3.6]
    write_tum_trajectory(tmp_path / "gt.txt", np.array([0.0, 1.0, 3.0]), poses)   # frame 2 has no GT
    ds = open_dataset(folder, size=None, frames="1:4", intrinsics=[25, 25, 14.5, 9.5], groundtruth=tmp_path / "gt.txt")
    assert ds.frames_with_gt_pose == 2 and ds[0].pose[2, 3] == 1.2 and ds[1].pose is None
    assert ds.gt_poses()[2][2, 3] == 3.6
    with pytest.raises(DatasetError, match="data.groundtruth is for folder and kitti datasets, not tum"):
        open_dataset(make_tum(tmp_path / "seq"), groundtruth=tmp_path / "gt.txt")


def test_auto_intrinsics_replace_a_readers_own_and_a_new_camera_keeps_the_frames(tmp_path):
    ds = open_dataset(make_tum(tmp_path / "seq"), intrinsics="auto", size=[16, 12])
    assert ds.native_camera.estimated and ds.distortion is None and ds.camera.estimated
    estimate = Camera(20.0, 20.0, ds.native_camera.cx, ds.native_camera.cy, ds.native_camera.width,
                      ds.native_camera.height)
    calibrated = ds.with_native_camera(estimate)
    assert not calibrated.camera.estimated and ds.camera.estimated            # the original keeps its guess
    assert calibrated.camera.fx == pytest.approx(20.0 * 16 / ds.native_camera.width)
    np.testing.assert_array_equal(calibrated[1].image, ds[1].image)          # no distortion: the same pixels


def test_video_reader(tmp_path):
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for n in range(6):
        writer.write(np.full((48, 64, 3), 30 * n, np.uint8))
    writer.release()
    ds = open_dataset(video, intrinsics=[50, 50, 31.5, 23.5], size=[32, 24])
    assert ds.kind == "folder" and len(ds) == 6 and np.allclose(ds.timestamps, np.arange(6) / 10.0)
    assert ds[4].image.shape == (24, 32, 3)
    assert [round(float(ds[n].image.mean()) * 255 / 30) for n in (4, 1, 2)] == [4, 1, 2]  # seeks both ways
    guessed = open_dataset(video).native_camera     # no camera.yaml, no data.intrinsics: the run estimates them
    assert guessed.estimated and (guessed.cx, guessed.cy) == (31.5, 23.5) and guessed.fx == guessed.fy == 0.8 * 64


# ------------------------------------------------------------------------------------- bad input


def test_bad_input_errors(tmp_path):
    with pytest.raises(DatasetError) as error:
        open_dataset(tmp_path / "nowhere")
    assert_one_line_error(error, str(tmp_path / "nowhere"))

    root = make_tum(tmp_path / "seq")
    (root / "rgb.txt").rename(root / "rgb_list.txt")
    with pytest.raises(DatasetError) as error:
        open_dataset(root, kind="tum")
    assert_one_line_error(error, "rgb.txt", str(root))

    broken = make_tum(tmp_path / "broken")
    first = sorted((broken / "rgb").iterdir())[0]
    first.write_bytes(b"not an image")
    with pytest.raises(DatasetError) as error:
        open_dataset(broken)
    assert_one_line_error(error, str(first), "cannot read image")

    plain = tmp_path / "plain"
    write_image(plain / "a.png", np.zeros((8, 8, 3), np.uint8))
    assert open_dataset(plain).camera.estimated
    with pytest.raises(DatasetError) as error:
        open_dataset(plain, intrinsics="calibrated")
    assert_one_line_error(error, "data.intrinsics", "auto")

    with pytest.raises(DatasetError) as error:
        open_dataset(make_tum(tmp_path / "seq2"), frames="7:9")
    assert_one_line_error(error, "data.frames", "selects no frames")

    (root / "rgb_list.txt").rename(root / "rgb.txt")
    (root / "camera.yaml").write_text("fx: 30\nfy: 31\ncx: 15.5\nwidth: 32\nheight: 24\nfov: 3\n")
    with pytest.raises(DatasetError) as error:
        open_dataset(root)
    assert_one_line_error(error, "camera.yaml", "fov", "cy")

    with pytest.raises(DatasetError) as error:
        open_dataset(tmp_path / "seq2", kind="nuscenes")
    assert_one_line_error(error, "data.kind")


# ------------------------------------------------------------------------------ trajectory files


def test_tum_trajectory_file_round_trip(tmp_path):
    from scipy.spatial.transform import Rotation

    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, :3, :3] = Rotation.random(5, random_state=3).as_matrix()
    poses[:, :3, 3] = np.arange(15).reshape(5, 3)
    times = 1305031229.528748 + np.arange(5) / 30
    path = write_tum_trajectory(tmp_path / "out" / "trajectory.txt", times, poses)
    assert [p.name for p in path.parent.iterdir()] == ["trajectory.txt"]  # no temporary file left
    read_times, read_poses = read_tum_trajectory(path)
    assert np.allclose(read_times, times, atol=1e-6, rtol=0) and np.allclose(read_poses, poses, atol=1e-8)
    path.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError) as error:
        read_tum_trajectory(path)
    assert_one_line_error(error, f"{path}:2")


def test_a_pixel_budget_keeps_the_aspect_ratio():
    assert budget_size(1920, 1080, 76800) == (370, 208)
    assert budget_size(640, 480, 76800) == (320, 240)


def _wide_video(path):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (192, 108))   # 16:9
    for n in range(2):
        writer.write(np.full((108, 192, 3), 30 * n, np.uint8))
    writer.release()
    return path


def test_folder_config_keeps_a_wide_videos_field_of_view(tmp_path):
    video = _wide_video(tmp_path / "phone.avi")
    for name in ("folder", "phone"):
        cfg = load_config(name, [f"data.path={video}", "data.intrinsics=[150, 150, 95.5, 53.5]", "data.pixels=4800"])
        ds = dataset_from_config(cfg)
        assert (ds.camera.width, ds.camera.height) == (92, 52) and ds[0].image.shape == (52, 92, 3)
        # the whole frame, scaled: the principal point stays at the centre, the focal length scales by 92/192
        assert ds.camera.fx == pytest.approx(150 * 92 / 192, rel=0.01)
        assert ds.camera.cx == pytest.approx(95.5 * 92 / 192 + 0.5 * (92 / 192 - 1), abs=0.3)


def test_a_fixed_size_that_crops_says_how_much(tmp_path, caplog):
    video = _wide_video(tmp_path / "phone.avi")
    with caplog.at_level("WARNING", logger="fgslam"):
        open_dataset(video, intrinsics=[150, 150, 95.5, 53.5], size=[64, 48])
    assert "data.size=[64, 48] crops 25% of the 192x108 frames" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="fgslam"):
        open_dataset(video, intrinsics=[150, 150, 95.5, 53.5], size=4800)
    assert caplog.text == ""


def test_read_ahead_yields_the_frames_in_order_reading_the_next_on_another_thread():
    import threading

    from fgslam.data import read_ahead

    class Frames:
        readers: list = []

        def __getitem__(self, i):
            self.readers.append(threading.get_ident())
            return i * 10

    frames = Frames()
    assert list(read_ahead(frames, [3, 1, 2])) == [30, 10, 20]
    assert threading.get_ident() not in frames.readers
    assert list(read_ahead(frames, [])) == []

"""`fgslam export`: the COLMAP model (binary and text), nerfstudio's transforms.json and the map PLY, read back
the way the tools that use them read them, against the run's trajectory, frames and PSNR."""
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pycolmap
import pytest
import torch
import yaml
from plyfile import PlyData

from fgslam.cli import main
from fgslam.config import load_config
from fgslam.data import Camera, DatasetError, dataset_from_config
from fgslam.data.synth import DEPTH_SCALE, generate
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.eval.image import psnr
from fgslam.eval.run import heldout_frames
from fgslam.export import check_frames, map_points
from fgslam.export.depth import depth_png, is_metric
from fgslam.export.frames import centred_window, cut, window_camera
from fgslam.pipeline import run
from fgslam.refine import native_size_config
from mapping.gaussians import GaussianModel
from mapping.ply import load_ply, save_ply
from mapping.rasterize import DEFAULT_FAR, rasterize
from mapping.sh import sh_to_rgb

TINY = ["mapping.iters_per_keyframe=4", "mapping.final_iters=10", "tracking.warmup=4", "backend.every=3",
        "viz.rerun=off"]
CROP = (slice(2, 138), slice(5, 189))          # of the 192x144 render: 184x136, principal point off the centre


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A camera whose principal point is off the image centre: the synthetic scene's frames and depths cropped,
    camera.yaml to match."""
    scene = generate(tmp_path_factory.mktemp("export") / "scene", frames=24, size=(192, 144), seed=1)
    for png in sorted((scene / "rgb").glob("*.png")) + sorted((scene / "depth").glob("*.png")):
        cv2.imwrite(str(png), cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[CROP])
    camera = yaml.safe_load((scene / "camera.yaml").read_text())
    camera.update(cx=camera["cx"] - CROP[1].start, cy=camera["cy"] - CROP[0].start, width=184, height=136)
    (scene / "camera.yaml").write_text(yaml.safe_dump(camera, sort_keys=False))
    return scene


def _run(scene, out, *overrides):
    """A run of `scene` at half its resolution."""
    return run(load_config("synthetic", TINY + [f"data.path={scene}", f"out={out}", "data.size=[92, 68]",
                                                *overrides]), progress=False)


@pytest.fixture(scope="module")
def run_dir(scene, tmp_path_factory):
    """A monocular run: its units are its own."""
    return _run(scene, tmp_path_factory.mktemp("export") / "run")


@pytest.fixture(scope="module")
def metric_run_dir(scene, tmp_path_factory):
    """A run in metres (on the GT poses) whose map is seeded from the scene's GT depth (the only depth it fuses:
    a metric `files` prior), so that its depth is the scene's up to the map's fit, and what an export's
    depths are checked against is the export, not the SLAM's depth."""
    return _run(scene, tmp_path_factory.mktemp("export") / "metric", "data.frames='0:12'", "tracking.source=gt",
                "mono.kind=files", f"mono.path={scene / 'depth'}", "mono.metric=true",
                f"mono.png_scale={DEPTH_SCALE}", "fusion.mode=mono")


@pytest.fixture(scope="module")
def colmap_export(run_dir):
    assert main(["export", str(run_dir), "--to", "colmap", "-q"]) == 0
    return run_dir / "export-colmap"


def _run_camera(run_dir, **data) -> Camera:
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    cfg["data"].update(data)
    return dataset_from_config(cfg).camera


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def reference_3dgs_load(path):
    """The original 3DGS `GaussianModel.load_ply` (max_sh_degree 3) in numpy, with its activations."""
    v = PlyData.read(str(path)).elements[0]
    xyz = np.stack([np.asarray(v[k]) for k in "xyz"], axis=1)
    features_dc = np.stack([np.asarray(v[f"f_dc_{c}"]) for c in range(3)], axis=1)[:, :, None]     # (N, 3, 1)
    extra_names = sorted((p.name for p in v.properties if p.name.startswith("f_rest_")), key=lambda n: int(n[7:]))
    assert len(extra_names) == 3 * (3 + 1) ** 2 - 3
    features_extra = np.stack([np.asarray(v[n]) for n in extra_names], axis=1).reshape(len(xyz), 3, 15)
    scales = np.stack([np.asarray(v[f"scale_{i}"]) for i in range(3)], axis=1)
    rots = np.stack([np.asarray(v[f"rot_{i}"]) for i in range(4)], axis=1)
    return {"means": xyz, "features": np.concatenate([features_dc, features_extra], axis=2).transpose(0, 2, 1),
            "scales": np.exp(scales), "opacities": _sigmoid(np.asarray(v["opacity"])),
            "quats": rots / np.linalg.norm(rots, axis=1, keepdims=True)}


def test_map_ply_reads_as_the_original_3dgs_loads_it_and_renders_the_runs_psnr(run_dir, colmap_export):
    path = colmap_export / "gaussians.ply"
    names = [p.name for p in PlyData.read(str(path))["vertex"].properties]
    assert names == (["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]      # 3DGS's writer's order
                     + [f"f_rest_{i}" for i in range(45)] + ["opacity"] + [f"scale_{i}" for i in range(3)]
                     + [f"rot_{i}" for i in range(4)])
    g = {k: torch.from_numpy(np.ascontiguousarray(v, np.float32)) for k, v in reference_3dgs_load(path).items()}
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    dataset = dataset_from_config(cfg)
    c = dataset.camera
    near = cfg["mapping"]["near"] * float(np.load(run_dir / "map_state.npz")["scene_scale"])
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    frames = heldout_frames(len(poses), json.loads((run_dir / "run_info.json").read_text())["keyframe_frames"])
    scores = []
    for i in frames:
        centre = torch.from_numpy(poses[i][:3, 3]).float()
        directions = torch.nn.functional.normalize(g["means"] - centre, dim=1)
        out = rasterize(g["means"], g["quats"], g["scales"], g["opacities"], sh_to_rgb(g["features"], directions),
                        torch.from_numpy(np.linalg.inv(poses[i])).float(), (c.fx, c.fy, c.cx + 0.5, c.cy + 0.5),
                        c.width, c.height, backend="cpu", near=near, far=DEFAULT_FAR)
        scores.append(psnr(out.color.clamp(0, 1).permute(1, 2, 0).numpy(), dataset[i].image))
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert frames and abs(np.mean(scores) - metrics["psnr_heldout"]) < 0.1
    ours = load_ply(path)                                                   # fgslam's reader: the run's map
    run_map = load_ply(run_dir / "gaussians.ply")
    assert ours.sh_degree == run_map.sh_degree == 0
    assert all(torch.equal(ours.params[k], run_map.params[k]) for k in ours.params)


def test_the_original_3dgs_loader_reads_our_sh_coefficients_in_their_order(tmp_path):
    g = torch.Generator().manual_seed(2)
    model = GaussianModel(2)
    model.replace({"means": torch.randn(6, 3, generator=g), "log_scales": torch.randn(6, 3, generator=g),
                   "quats": torch.randn(6, 4, generator=g), "opacity_logits": torch.randn(6, generator=g),
                   "sh_dc": torch.randn(6, 3, generator=g), "sh_rest": torch.randn(6, 8, 3, generator=g)},
                  torch.zeros(6, dtype=torch.int64))
    loaded = reference_3dgs_load(save_ply(tmp_path / "g.ply", model))
    p = {k: v.detach().numpy() for k, v in model.params.items()}
    assert loaded["features"].shape == (6, 16, 3)
    np.testing.assert_array_equal(loaded["features"][:, 0], p["sh_dc"])
    np.testing.assert_array_equal(loaded["features"][:, 1:9], p["sh_rest"])
    assert not loaded["features"][:, 9:].any()                                 # degree 3's band: zeros
    np.testing.assert_allclose(loaded["scales"], np.exp(p["log_scales"]), rtol=1e-6)
    np.testing.assert_allclose(loaded["opacities"], _sigmoid(p["opacity_logits"]), rtol=1e-6)


def test_colmap_binary_model_holds_the_runs_camera_poses_and_tracks(run_dir, colmap_export):
    model = pycolmap.Reconstruction()
    model.read_binary(str(colmap_export / "sparse" / "0"))
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    points, _ = map_points(load_ply(run_dir / "gaussians.ply"))
    assert (model.num_cameras(), model.num_images(), model.num_points3D()) == (1, len(poses), len(points))
    camera, run_camera = model.cameras[1], _run_camera(run_dir)
    assert (camera.model.name, camera.width, camera.height) == ("PINHOLE", 92, 68)
    np.testing.assert_allclose(camera.params, [run_camera.fx, run_camera.fy, run_camera.cx + 0.5, run_camera.cy + 0.5])
    for image in model.images.values():
        T_cw = np.linalg.inv(poses[int(image.name[:5])])
        np.testing.assert_allclose(image.cam_from_world().rotation.matrix(), T_cw[:3, :3], atol=1e-12)
        np.testing.assert_allclose(image.projection_center(), poses[int(image.name[:5])][:3, 3], atol=1e-9)
        observed = [(k, p) for k, p in enumerate(image.points2D) if p.has_point3D()]
        assert observed and len(observed) == image.num_points2D()
        cells = set()
        for k, p in observed:
            xyz = model.points3D[p.point3D_id].xyz
            assert (T_cw[:3, :3] @ xyz + T_cw[:3, 3])[2] > 0                 # in front
            assert 0 <= p.xy[0] < 92 and 0 <= p.xy[1] < 68                    # inside
            np.testing.assert_allclose(p.xy, image.project_point(xyz), atol=1e-6)
            assert any(e.image_id == image.image_id and e.point2D_idx == k
                       for e in model.points3D[p.point3D_id].track.elements)
            cells.add((p.xy // 8).tobytes())
        assert len(cells) == len(observed)                                   # one point per 8x8 cell
    assert model.compute_mean_reprojection_error() < 1e-6
    text = pycolmap.Reconstruction()
    text.read_text(str(colmap_export / "sparse" / "0"))
    assert text.compute_num_observations() == model.compute_num_observations() > len(poses)


def read_images_line_by_line(path):
    """images.txt as gsplat's COLMAP loader (pycolmap's old SceneManager) reads it: line by line until the
    first empty one, a pose line and a POINTS2D line per image."""
    images = {}
    with open(path) as f:
        is_pose_line = False
        for line in iter(lambda: f.readline().strip(), ""):
            if line.startswith("#"):
                continue
            is_pose_line = not is_pose_line
            data = line.split()
            if is_pose_line:
                name, (w, x, y, z), t = data[-1], (float(v) for v in data[1:5]), np.array(data[5:8], float)
                R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                              [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                              [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            else:
                images[name] = (-R.T @ t, np.array([np.uint64(v) for v in data[2::3]]))
    return images


def test_colmap_text_model_reads_line_by_line_to_its_last_image(run_dir, colmap_export):
    images = read_images_line_by_line(colmap_export / "sparse" / "0" / "images.txt")
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    assert sorted(images) == [f"{i:05d}.png" for i in range(len(poses))]
    point_ids = {int(line.split()[0]) for line in (colmap_export / "sparse" / "0" / "points3D.txt").read_text()
                 .splitlines() if not line.startswith("#")}
    for i, T_wc in enumerate(poses):
        centre, ids = images[f"{i:05d}.png"]
        np.testing.assert_allclose(centre, T_wc[:3, 3], atol=1e-9)
        assert len(ids) and set(ids.tolist()) <= point_ids
        assert cv2.imread(str(colmap_export / "images" / f"{i:05d}.png")).shape == (68, 92, 3)


def test_a_run_without_a_map_exports_its_poses_and_frames(run_dir, tmp_path):
    tracked = tmp_path / "tracked"
    shutil.copytree(run_dir, tracked, ignore=shutil.ignore_patterns("gaussians.ply", "export-*"))
    assert main(["export", str(tracked), "--to", "colmap", "-q"]) == 0
    model = pycolmap.Reconstruction(tracked / "export-colmap" / "sparse" / "0")
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    assert model.num_images() == len(poses) and model.num_points3D() == 0
    assert not (tracked / "export-colmap" / "gaussians.ply").exists()


def test_nerfstudio_transforms_are_the_runs_poses_in_opengl_convention(run_dir, caplog):
    with caplog.at_level("INFO", logger="fgslam"):
        assert main(["export", str(run_dir), "--to", "nerfstudio", "-q"]) == 0
    assert "no depths: the run is not in metres (tracking.source=slam" in caplog.text
    out = run_dir / "export-nerfstudio"
    transforms = json.loads((out / "transforms.json").read_text())
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["num_frames"] == len(transforms["frames"]) == len(poses)
    camera = _run_camera(run_dir)
    assert (transforms["w"], transforms["h"], transforms["cx"], transforms["cy"]) == (92, 68, camera.cx + 0.5,
                                                                                      camera.cy + 0.5)
    for frame, T_wc in zip(transforms["frames"], poses):
        M = np.array(frame["transform_matrix"])
        np.testing.assert_allclose(M[:3, 3], T_wc[:3, 3], atol=1e-12)
        np.testing.assert_allclose(-M[:3, 2], T_wc[:3, 2], atol=1e-12)      # OpenGL looks down -z
        np.testing.assert_allclose(-M[:3, 1], T_wc[:3, 1], atol=1e-12)      # ... with y up
        np.testing.assert_allclose(M[:3, 0], T_wc[:3, 0], atol=1e-12)
        image = cv2.imread(str(out / frame["file_path"]))
        assert image.shape == (transforms["h"], transforms["w"], 3)
        assert "depth_file_path" not in frame
    assert not (out / "depths").exists()
    points = PlyData.read(str(out / transforms["ply_file_path"]))["vertex"]
    assert points.count == len(map_points(load_ply(run_dir / "gaussians.ply"))[0])


def _depths(folder, transforms) -> np.ndarray:
    """The depth images transforms.json names, in metres (nerfstudio's default scale: millimetres)."""
    depths = []
    for frame in transforms["frames"]:
        assert frame["depth_file_path"] == frame["file_path"].replace("images/", "depths/")
        png = cv2.imread(str(folder / frame["depth_file_path"]), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (transforms["h"], transforms["w"])
        depths.append(png / 1000.0)
    return np.stack(depths)


def _export_depths(run_dir, out, *options):
    """A nerfstudio export of `run_dir` into `out` with `options`: its transforms.json and depths."""
    assert main(["export", str(run_dir), "--to", "nerfstudio", "--out", str(out), "-q", *options]) == 0
    transforms = json.loads((out / "transforms.json").read_text())
    return transforms, _depths(out, transforms)


@pytest.fixture(scope="module")
def metric_export(metric_run_dir):
    return _export_depths(metric_run_dir, metric_run_dir / "export-nerfstudio")


@pytest.mark.parametrize("resolution", ["run", "native"])
def test_nerfstudio_depths_of_a_metric_run_are_the_scenes_depth_in_millimetres(metric_run_dir, metric_export, tmp_path,
                                                                               resolution):
    """Tolerance: on the pixels the map covers (nearly all: over 95% of those with GT depth), the median relative
    error is under 6% over all frames and under 10% in each (measured: 3.7%, at most 5.0%: a map fitted in a
    few steps per keyframe, as the fixture's is)."""
    transforms, depths = metric_export if resolution == "run" else _export_depths(
        metric_run_dir, tmp_path / "native", "--resolution", "native")
    cfg = yaml.safe_load((metric_run_dir / "config.yaml").read_text())
    dataset = dataset_from_config(cfg if resolution == "run" else native_size_config(cfg))
    assert (transforms["w"], transforms["h"]) == ((92, 68) if resolution == "run" else (184, 136))
    assert len(depths) == len(read_tum_trajectory(metric_run_dir / "trajectory.txt")[0])
    scene_pngs = sorted((Path(cfg["data"]["path"]) / "depth").glob("*.png"))
    errors = []
    for i, depth in enumerate(depths):
        gt = dataset[i].depth
        if resolution == "native":      # the scene's own depth PNGs
            np.testing.assert_allclose(gt, cv2.imread(str(scene_pngs[i]), cv2.IMREAD_UNCHANGED) / DEPTH_SCALE,
                                       atol=1e-6)
        covered = (depth > 0) & (gt > 0)
        assert covered.sum() > 0.95 * (gt > 0).sum()
        errors.append(np.abs(depth[covered] - gt[covered]) / gt[covered])
        assert np.median(errors[-1]) < 0.10, (i, np.median(errors[-1]))
    assert np.median(np.concatenate(errors)) < 0.06


def test_nerfstudio_depths_of_a_centred_principal_point_are_the_cropped_depths(metric_run_dir, metric_export,
                                                                               tmp_path):
    (plain, depths) = metric_export
    centred, cropped = _export_depths(metric_run_dir, tmp_path / "centred", "--centre-principal-point")
    assert (centred["cx"], centred["cy"]) == (centred["w"] / 2, centred["h"] / 2)
    dx, dy = plain["cx"] - centred["cx"], plain["cy"] - centred["cy"]
    assert (dx, dy) != (0, 0) and dx == round(dx) >= 0 and dy == round(dy) >= 0      # this camera: whole pixels
    x0, y0 = int(dx), int(dy)
    window = depths[:, y0:y0 + centred["h"], x0:x0 + centred["w"]]
    both = (window > 0) & (cropped > 0)
    assert both.sum() > 0.99 * (window > 0).sum()
    difference = np.abs(cropped - window)[both]      # the same render, up to its tiles (binned from another corner)
    assert np.mean(difference <= 1e-3) > 0.99 and np.max(difference / window[both]) < 0.01


@pytest.mark.parametrize("tracking, plugins, metric", [
    ("slam", [], False),
    ("gt", [], True),
    ("file", [], True),
    ("slam", ["sparse_depth"], True),
    ("slam", ["position_prior"], True),
    ("slam", ["my_plugins.module:factory"], False),
])
def test_a_run_is_metric_when_given_poses_or_a_plugin_fix_its_scale(tracking, plugins, metric):
    assert is_metric({"tracking": {"source": tracking}, "graph": {"plugins": plugins}}) is metric


def test_depth_pngs_are_millimetres_and_zero_where_there_is_none():
    depth = np.array([[1.2344, 0.0, -1.0], [np.nan, 65.535, 65.6]])
    np.testing.assert_array_equal(depth_png(depth), [[1234, 0, 0], [0, 65535, 0]])


def test_native_resolution_export_of_a_moved_dataset(run_dir, colmap_export, tmp_path, capfd):
    moved_run = tmp_path / "run"
    shutil.copytree(run_dir, moved_run, ignore=shutil.ignore_patterns("export-*"))
    cfg = yaml.safe_load((moved_run / "config.yaml").read_text())
    scene = tmp_path / "moved"
    shutil.copytree(cfg["data"]["path"], scene)
    cfg["data"]["path"] = str(tmp_path / "gone")
    (moved_run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["export", str(moved_run), "--to", "colmap", "-q"]) == 2
    assert "gone: no such dataset folder" in capfd.readouterr().err
    out = tmp_path / "native"
    assert main(["export", str(moved_run), "--to", "colmap", "--data", str(scene), "--resolution", "native",
                 "--out", str(out), "-q"]) == 0
    native = yaml.safe_load((scene / "camera.yaml").read_text())
    model = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    camera = model.cameras[1]
    assert (camera.width, camera.height) == (native["width"], native["height"]) == (184, 136)
    np.testing.assert_allclose(camera.params, [native["fx"], native["fy"], native["cx"] + 0.5, native["cy"] + 0.5])
    at_run = pycolmap.Reconstruction(str(colmap_export / "sparse" / "0")).cameras[1]
    np.testing.assert_allclose(at_run.params[:2], camera.params[:2] / 2)      # the run's frames: half the size
    first = sorted((scene / "rgb").glob("*.png"))[0]
    assert np.array_equal(cv2.imread(str(out / "images" / "00000.png")), cv2.imread(str(first)))
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    for image in model.images.values():
        np.testing.assert_allclose(image.projection_center(), poses[int(image.name[:5])][:3, 3], atol=1e-9)


@pytest.mark.parametrize("resolution", ["run", "native"])
def test_a_centred_principal_point_keeps_poses_and_images_consistent(run_dir, tmp_path, resolution):
    models, images = {}, {}
    for centred in (False, True):
        out = tmp_path / str(centred)
        assert main(["export", str(run_dir), "--to", "colmap", "--resolution", resolution, "--out", str(out), "-q"]
                    + ["--centre-principal-point"] * centred) == 0
        models[centred] = pycolmap.Reconstruction(str(out / "sparse" / "0"))
        images[centred] = cv2.imread(str(out / "images" / "00005.png"))
    plain, centred = models[False].cameras[1], models[True].cameras[1]
    assert (centred.principal_point_x, centred.principal_point_y) == (centred.width / 2, centred.height / 2)
    assert (centred.focal_length_x, centred.focal_length_y) == (plain.focal_length_x, plain.focal_length_y)
    dx, dy = plain.principal_point_x - centred.principal_point_x, plain.principal_point_y - centred.principal_point_y
    assert (dx, dy) != (0, 0) and dx == round(dx) >= 0 and dy == round(dy) >= 0   # this camera: whole pixels
    x0, y0 = int(dx), int(dy)
    assert np.array_equal(images[True], images[False][y0:y0 + centred.height, x0:x0 + centred.width])
    moved = 0
    for name in (f"{i:05d}.png" for i in range(models[False].num_images())):
        a, b = (models[c].find_image_with_name(name) for c in (False, True))
        for point in models[False].points3D.values():
            xy, xy_centred = a.project_point(point.xyz), b.project_point(point.xyz)
            if xy is not None and xy_centred is not None:
                np.testing.assert_allclose(xy_centred, xy - [dx, dy], atol=0.5)
                moved += 1
    assert moved > 0


def test_a_sub_pixel_window_is_resampled_bilinearly():
    camera = Camera(50.0, 50.0, 13.3, 8.6, 30, 20)
    window = centred_window(camera)
    assert (window.width, window.height) == (27, 18)
    np.testing.assert_allclose((window.x0, window.y0), (0.3, 0.1), atol=1e-12)
    cropped = window_camera(camera, window)
    assert (cropped.cx, cropped.cy) == pytest.approx(((27 - 1) / 2, (18 - 1) / 2))
    y, x = np.mgrid[0:20, 0:30].astype(np.float64)
    image = np.stack([x, y, 2 * x - 3 * y], axis=-1)          # linear: bilinear resampling is exact on it
    yy, xx = np.mgrid[0:18, 0:27] + np.array([0.1, 0.3])[:, None, None]
    np.testing.assert_allclose(cut(image, window), np.stack([xx, yy, 2 * xx - 3 * yy], axis=-1), atol=1e-12)
    with pytest.raises(DatasetError, match="cx=-2.00: the principal point lies outside the 30x20 frames"):
        centred_window(Camera(50.0, 50.0, -2.0, 8.6, 30, 20))


def test_frames_of_another_sequence_are_refused(tmp_path):
    times = np.arange(6) / 30.0
    check_frames(SimpleNamespace(path=tmp_path, timestamps=np.r_[times, 0.3]), times, tmp_path / "trajectory.txt")
    shifted = times + np.r_[0, 0, 1e-3, 0, 0, 0]
    with pytest.raises(DatasetError, match=r"frame 2 is at t=0.067667 s, its pose in .*trajectory.txt at t=0.066667"):
        check_frames(SimpleNamespace(path=tmp_path, timestamps=shifted), times, tmp_path / "trajectory.txt")


def test_export_errors_name_the_problem(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--to", "colmap"]) == 2
    assert "config.yaml: missing, not an fgslam run directory" in capsys.readouterr().err

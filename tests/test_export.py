"""`fgslam export`: a COLMAP text model and nerfstudio's transforms.json, read back against trajectory.txt."""
import json

import cv2
import numpy as np
import pytest
from plyfile import PlyData

from fgslam.cli import main
from fgslam.config import load_config
from fgslam.data.trajectory import read_tum_trajectory
from fgslam.export import map_points
from fgslam.pipeline import run
from fgslam.synth import generate

TINY = ["mapping.iters_per_keyframe=4", "mapping.final_iters=10", "tracking.warmup=4", "backend.every=3",
        "viz.rerun=off"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    scene = generate(root / "scene", frames=16, size=(128, 96), seed=0)
    return run(load_config("synthetic", TINY + [f"data.path={scene}", f"out={root / 'run'}"]), progress=False)


def _read_colmap_images(path):
    """Our own reader of images.txt: name -> camera centre, from COLMAP's documented layout (qw qx qy qz
    tx ty tz of world-to-camera, then a POINTS2D line)."""
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    centres = {}
    for header in lines[::2]:
        fields = header.split()
        w, x, y, z = (float(v) for v in fields[1:5])
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        centres[fields[9]] = -R.T @ np.array([float(v) for v in fields[5:8]])
    return centres


def test_colmap_model_has_the_runs_camera_centres(run_dir, tmp_path):
    out = tmp_path / "colmap"
    assert main(["export", str(run_dir), "--to", "colmap", "--out", str(out), "-q"]) == 0
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    centres = _read_colmap_images(out / "sparse" / "0" / "images.txt")
    assert sorted(centres) == [f"{i:05d}.png" for i in range(len(poses))]
    for i, T_wc in enumerate(poses):
        np.testing.assert_allclose(centres[f"{i:05d}.png"], T_wc[:3, 3], atol=1e-9)
        assert cv2.imread(str(out / "images" / f"{i:05d}.png")).shape == (96, 128, 3)
    pycolmap = pytest.importorskip("pycolmap", reason="pycolmap (the bench extra) reads the model independently")
    model = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert model.num_images() == len(poses) and model.num_cameras() == 1
    camera = model.cameras[1]
    assert (camera.model.name, camera.width, camera.height) == ("PINHOLE", 128, 96)
    for image in model.images.values():
        np.testing.assert_allclose(image.projection_center(), poses[int(image.name[:5])][:3, 3], atol=1e-9)
    assert model.num_points3D() == len(map_points(run_dir / "gaussians.ply")[0]) > 0


def test_nerfstudio_transforms_are_the_runs_poses_in_opengl_convention(run_dir):
    assert main(["export", str(run_dir), "--to", "nerfstudio", "-q"]) == 0
    out = run_dir / "export-nerfstudio"
    transforms = json.loads((out / "transforms.json").read_text())
    _, poses = read_tum_trajectory(run_dir / "trajectory.txt")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["num_frames"] == len(transforms["frames"]) == len(poses)
    assert (transforms["w"], transforms["h"]) == (128, 96)
    for frame, T_wc in zip(transforms["frames"], poses):
        M = np.array(frame["transform_matrix"])
        np.testing.assert_allclose(M[:3, 3], T_wc[:3, 3], atol=1e-12)
        np.testing.assert_allclose(-M[:3, 2], T_wc[:3, 2], atol=1e-12)      # OpenGL looks down -z
        np.testing.assert_allclose(-M[:3, 1], T_wc[:3, 1], atol=1e-12)      # ... with y up
        np.testing.assert_allclose(M[:3, 0], T_wc[:3, 0], atol=1e-12)
        image = cv2.imread(str(out / frame["file_path"]))
        assert image.shape == (transforms["h"], transforms["w"], 3)
    points = PlyData.read(str(out / transforms["ply_file_path"]))["vertex"]
    assert points.count == len(map_points(run_dir / "gaussians.ply")[0])


def test_export_errors_name_the_problem(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--to", "colmap"]) == 2
    assert "config.yaml: missing, not an fgslam run directory" in capsys.readouterr().err

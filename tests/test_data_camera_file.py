"""data.camera_file: a COLMAP cameras.txt of every supported model and a Kalibr camchain read into the camera and
distortion they describe (COLMAP's checked against pycolmap's own projection), in place of a dataset's own."""
import cv2
import numpy as np
import pytest

from fgslam.config import absolute_paths, load_config
from fgslam.data import Camera, DatasetError, dataset_from_config, open_dataset

WIDTH, HEIGHT = 64, 48
HEADER = "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
COLMAP = {   # model: (params, fgslam's (fx, fy, cx, cy): COLMAP's principal point half a pixel on, lens, coefficients)
    "SIMPLE_PINHOLE": ([52.0, 32.1, 24.3], (52.0, 52.0, 31.6, 23.8), None, None),
    "PINHOLE": ([52.0, 51.0, 32.1, 24.3], (52.0, 51.0, 31.6, 23.8), None, None),
    "SIMPLE_RADIAL": ([52.0, 32.1, 24.3, -0.08], (52.0, 52.0, 31.6, 23.8), "pinhole", [-0.08, 0, 0, 0]),
    "RADIAL": ([52.0, 32.1, 24.3, -0.08, 0.02], (52.0, 52.0, 31.6, 23.8), "pinhole", [-0.08, 0.02, 0, 0]),
    "OPENCV": ([52.0, 51.0, 32.1, 24.3, -0.08, 0.02, 0.001, -0.002], (52.0, 51.0, 31.6, 23.8), "pinhole",
               [-0.08, 0.02, 0.001, -0.002]),
    "OPENCV_FISHEYE": ([40.0, 39.0, 32.1, 24.3, 0.03, -0.01, 0.004, -0.001], (40.0, 39.0, 31.6, 23.8), "fisheye",
                       [0.03, -0.01, 0.004, -0.001]),
}
CAMCHAIN = """cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.28, 0.07, 0.0002, 1.76e-05]
  distortion_model: radtan
  intrinsics: [45.8, 45.7, 31.7, 24.8]
  resolution: [64, 48]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.11]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  distortion_coeffs: [-0.29, 0.08, 0.0001, 1.0e-05]
  distortion_model: radtan
  intrinsics: [46.0, 45.9, 32.0, 24.0]
  resolution: [64, 48]
  rostopic: /cam1/image_raw
"""


@pytest.fixture
def images(tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()
    rng = np.random.default_rng(2)
    for n in range(2):
        assert cv2.imwrite(str(folder / f"{n:06d}.png"), rng.integers(0, 255, (HEIGHT, WIDTH, 3), dtype=np.uint8))
    return folder


def colmap_file(path, *rows):
    path.write_text(HEADER + f"# Number of cameras: {len(rows)}\n" + "".join(
        f"{n} {model} {WIDTH} {HEIGHT} {' '.join(map(str, params))}\n" for n, (model, params) in enumerate(rows, 1)))
    return path


@pytest.mark.parametrize("model", list(COLMAP))
def test_a_colmap_camera_of_every_model_is_the_camera_and_distortion_it_describes(images, tmp_path, model):
    params, intrinsics, lens, coefficients = COLMAP[model]
    ds = open_dataset(images, camera_file=colmap_file(tmp_path / "cameras.txt", (model, params)), size=None)
    assert ds.native_camera == Camera(*intrinsics, WIDTH, HEIGHT) and not ds.camera.estimated
    if lens is None:
        assert ds.distortion is None and ds.camera == ds.native_camera
    else:
        assert ds.distortion.model == lens and ds.distortion.coefficients.tolist() == coefficients


@pytest.mark.parametrize("model", [m for m in COLMAP if m != "SIMPLE_PINHOLE"])
def test_colmap_projects_a_point_where_the_camera_read_from_its_file_does(images, tmp_path, model):
    """Half a pixel apart: COLMAP's pixel centres are at half-integers."""
    pycolmap = pytest.importorskip("pycolmap")
    params = COLMAP[model][0]
    ds = open_dataset(images, camera_file=colmap_file(tmp_path / "cameras.txt", (model, params)), size=None)
    theirs = pycolmap.Camera.create_from_model_name(1, model, 1.0, WIDTH, HEIGHT)
    theirs.params = params
    points = np.array([[0.1, 0.2, 1.0], [-0.5, 0.3, 1.2], [0.6, -0.45, 0.9]])
    K, distortion = ds.native_camera.K, ds.distortion
    if distortion is not None and distortion.model == "fisheye":
        ours, _ = cv2.fisheye.projectPoints(points.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K,
                                            distortion.coefficients)
    else:
        ours, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K,
                                    np.zeros(4) if distortion is None else distortion.coefficients)
    np.testing.assert_allclose(ours.reshape(-1, 2) + 0.5, theirs.img_from_cam(points), atol=1e-6)


def test_a_kalibr_camchain_gives_cam0_and_the_config_key_is_a_path(images, tmp_path, monkeypatch):
    camchain = tmp_path / "camchain.yaml"
    camchain.write_text(CAMCHAIN)
    monkeypatch.chdir(tmp_path)
    cfg = load_config("folder", [f"data.path={images}", "data.camera_file=camchain.yaml", "data.pixels=null",
                                 "data.size=null"])
    assert absolute_paths(cfg)["data"]["camera_file"] == str(camchain)     # config.yaml keeps it absolute
    ds = dataset_from_config(cfg)
    assert ds.native_camera == Camera(45.8, 45.7, 31.7, 24.8, WIDTH, HEIGHT)
    assert ds.distortion.model == "pinhole" and ds.distortion.coefficients.tolist() == [-0.28, 0.07, 0.0002, 1.76e-05]
    fisheye = tmp_path / "fisheye.yaml"
    fisheye.write_text(CAMCHAIN.replace("distortion_model: radtan", "distortion_model: equidistant", 1))
    assert open_dataset(images, camera_file=fisheye).distortion.model == "fisheye"
    # data.intrinsics overrides the file, as it overrides a dataset's own calibration (and drops its distortion)
    given = open_dataset(images, camera_file=camchain, intrinsics=[50, 50, 31.5, 23.5], size=None)
    assert given.native_camera.intrinsics == (50, 50, 31.5, 23.5) and given.distortion is None


def test_a_camera_file_replaces_a_datasets_own_calibration(tmp_path):
    from fgslam.data.synth import generate
    scene = generate(tmp_path / "scene", frames=2, size=(WIDTH, HEIGHT), seed=1)        # with its camera.yaml
    params = COLMAP["OPENCV"][0]
    ds = open_dataset(scene, camera_file=colmap_file(tmp_path / "cameras.txt", ("OPENCV", params)), size=None)
    assert ds.native_camera.intrinsics == COLMAP["OPENCV"][1] and ds.distortion.model == "pinhole"


def assert_one_line(error, *needles):
    message = str(error.value)
    assert "\n" not in message, message
    for needle in needles:
        assert needle in message, message


def test_a_colmap_file_of_one_camera_repeated_is_that_camera_and_of_several_is_refused(images, tmp_path):
    pinhole = ("PINHOLE", COLMAP["PINHOLE"][0])
    same = colmap_file(tmp_path / "same.txt", pinhole, pinhole)
    assert open_dataset(images, camera_file=same).native_camera.intrinsics == COLMAP["PINHOLE"][1]
    several = colmap_file(tmp_path / "several.txt", pinhole, ("SIMPLE_PINHOLE", COLMAP["SIMPLE_PINHOLE"][0]))
    with pytest.raises(DatasetError) as error:
        open_dataset(images, camera_file=several)
    assert_one_line(error, f"{several}: 2 cameras that differ (lines 4 and 5)")


@pytest.mark.parametrize("text, needle", [
    ("1 PINHOLE 64 48 52 51 32\n", "cameras.txt:4: PINHOLE takes 4 parameters (fx fy cx cy), got 3"),
    ("1 PINHOLE 64 x 52 51 32 24\n", "cameras.txt:4: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]'"),
    ("1 PINHOLE 64 48 -52 51 32 24\n", "cameras.txt:4: focal lengths must be positive"),
    ("", "cameras.txt: no cameras"),
])
def test_a_bad_colmap_row_names_its_line(images, tmp_path, text, needle):
    path = tmp_path / "cameras.txt"
    path.write_text(HEADER + "# Number of cameras: 1\n" + text)
    with pytest.raises(DatasetError) as error:
        open_dataset(images, camera_file=path)
    assert_one_line(error, needle)


@pytest.mark.parametrize("edit, needle", [
    (lambda text: text.replace("distortion_model: radtan", "distortion_model: fov", 1),
     "camchain.yaml: cam0.distortion_model: 'fov' is not supported"),
    (lambda text: text.replace("camera_model: pinhole", "camera_model: omni", 1),
     "camchain.yaml: cam0.camera_model: 'omni' is not supported (expected pinhole)"),
    (lambda text: text.replace("intrinsics: [45.8, 45.7, 31.7, 24.8]", "intrinsics: [45.8, 45.7]", 1),
     "camchain.yaml: cam0.intrinsics: expected 4 numbers"),
    (lambda text: text.replace("distortion_coeffs: [-0.28, 0.07, 0.0002, 1.76e-05]\n  distortion_model: radtan",
                               "distortion_coeffs: [0.1, 0.2, 0.3]\n  distortion_model: equidistant", 1),
     "camchain.yaml: cam0.distortion_coeffs=[0.1, 0.2, 0.3]: expected 4 fisheye coefficients"),
])
def test_a_bad_camchain_field_is_named(images, tmp_path, edit, needle):
    path = tmp_path / "camchain.yaml"
    path.write_text(edit(CAMCHAIN))
    with pytest.raises(DatasetError) as error:
        open_dataset(images, camera_file=path)
    assert_one_line(error, needle)

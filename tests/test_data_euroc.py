"""EuRoC ASL layout: a synthetic sequence written as EuRoC records it (distorted frames, nanosecond timestamps,
body-frame GT, a camera-to-body T_BS) reads back as the generator's pinhole frames and camera poses, and a run on
it tracks as one on a folder of the frames the reader undistorts."""
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from reader_runs import track, write_folder
from scipy.spatial.transform import Rotation

from fgslam.data import DatasetError, detect_kind, open_dataset, read_tum_trajectory
from fgslam.data.synth import generate
from fgslam.eval.trajectory import ate
from fgslam.geometry import invert_pose
from fgslam.pixels import from_pixels

SEED, SIZE, FOCAL = 3, (160, 120), 0.7          # generator: a wide pinhole that holds every distorted ray
EUROC_K = (150.0, 149.0, 80.4, 59.2)           # the recorded (distorted) camera
EUROC_DISTORTION = [-0.28, 0.07, 2e-4, 2e-5]   # EuRoC cam0's radial-tangential coefficients, rounded
START_NS = 1403636579763555584


def rigid(rotvec, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


T_BS = {"cam0": rigid([1.2, -0.3, 1.6], [-0.02, -0.06, 0.01]), "cam1": rigid([1.2, -0.3, 1.5], [-0.02, 0.05, 0.01])}


def distort(pinhole: np.ndarray, pinhole_K) -> np.ndarray:
    """The frame the EuRoC camera records of what the generator's pinhole sees: each distorted pixel samples the
    pinhole image at its undistorted ray (the inverse mapping, so cv2.remap can resample)."""
    height, width = pinhole.shape[:2]
    fx, fy, cx, cy = EUROC_K
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rays = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K, np.array(EUROC_DISTORTION), R=np.eye(3),
                               P=np.eye(3), criteria=criteria).reshape(height, width, 2)
    px, py, pcx, pcy = pinhole_K
    map_x, map_y = (px * rays[..., 0] + pcx).astype(np.float32), (py * rays[..., 1] + pcy).astype(np.float32)
    assert map_x.min() > 0 and map_x.max() < width - 1 and map_y.min() > 0 and map_y.max() < height - 1
    return cv2.remap(pinhole, map_x, map_y, cv2.INTER_LINEAR)


def write_euroc(root: Path, frames: int = 6) -> tuple[Path, np.ndarray, np.ndarray]:
    """``root/MH_synth/mav0`` from a synthetic scene: cam0 and cam1 (the same frames, different T_BS) and the body's
    GT 1 ms after each frame, none for the first frame. Returns mav0, the frames' ns timestamps, the camera poses."""
    scene = generate(root / "scene", frames=frames, size=SIZE, seed=SEED, focal=FOCAL)
    pinhole_K = [yaml.safe_load((scene / "camera.yaml").read_text())[k] for k in ("fx", "fy", "cx", "cy")]
    _, T_WC = read_tum_trajectory(scene / "groundtruth.txt")
    stamps = START_NS + np.round(np.arange(frames) * 1e9 / 30).astype(np.int64)
    mav0 = root / "MH_synth" / "mav0"
    for camera, T in T_BS.items():
        (mav0 / camera / "data").mkdir(parents=True)
        rows = ["#timestamp [ns],filename\n"]
        for stamp, image in zip(stamps, sorted((scene / "rgb").iterdir())):
            grey = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
            cv2.imwrite(str(mav0 / camera / "data" / f"{stamp}.png"), distort(grey, pinhole_K))
            rows.append(f"{stamp},{stamp}.png\n")
        (mav0 / camera / "data.csv").write_text("".join(rows))
        sensor = {"sensor_type": "camera", "comment": "synthetic", "T_BS": {"cols": 4, "rows": 4,
                  "data": [float(v) for v in T.ravel()]}, "rate_hz": 30, "resolution": list(SIZE),
                  "camera_model": "pinhole", "intrinsics": list(EUROC_K), "distortion_model": "radial-tangential",
                  "distortion_coefficients": EUROC_DISTORTION}
        (mav0 / camera / "sensor.yaml").write_text("# General sensor definitions.\n" + yaml.safe_dump(sensor))
    T_WB = T_WC @ invert_pose(T_BS["cam0"])
    q = Rotation.from_matrix(T_WB[:, :3, :3]).as_quat()            # x y z w
    rows = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
            "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
            "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n"]
    for n in range(1, frames):
        values = [*T_WB[n, :3, 3], q[n, 3], *q[n, :3], *[0.0] * 9]
        rows.append(f"{stamps[n] + 1_000_000}," + ",".join(repr(float(v)) for v in values) + "\n")
    (mav0 / "state_groundtruth_estimate0").mkdir()
    (mav0 / "state_groundtruth_estimate0" / "data.csv").write_text("".join(rows))
    return mav0, stamps, T_WC


@pytest.fixture(scope="module")
def euroc(tmp_path_factory):
    return write_euroc(tmp_path_factory.mktemp("euroc"))


def test_euroc_gt_is_the_generators_camera_poses(euroc):
    mav0, stamps, T_WC = euroc
    assert detect_kind(mav0) == detect_kind(mav0.parent) == "euroc"
    ds = open_dataset(mav0, size=None)
    assert ds.kind == "euroc" and ds.name == "euroc-MH_synth-cam0" and len(ds) == len(stamps)
    np.testing.assert_array_equal(ds.timestamps, stamps * 1e-9)
    assert ds[0].pose is None and ds.frames_with_gt_pose == len(stamps) - 1        # GT starts after the first frame
    np.testing.assert_allclose(ds.gt_poses()[1:], T_WC[1:], rtol=0, atol=1e-6)
    right = open_dataset(mav0.parent, size=None, camera="cam1")
    expected = T_WC[1:] @ invert_pose(T_BS["cam0"]) @ T_BS["cam1"]
    assert right.name == "euroc-MH_synth-cam1"
    np.testing.assert_allclose(right.gt_poses()[1:], expected, rtol=0, atol=1e-6)


def pinhole_view(image: np.ndarray, source_K, camera) -> np.ndarray:
    """``image`` of a pinhole with intrinsics ``source_K`` as the pinhole ``camera`` at the same pose sees it."""
    fx, fy, cx, cy = camera.intrinsics
    sx, sy, scx, scy = source_K
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float32)
    return cv2.remap(image, (u - cx) / fx * sx + scx, (v - cy) / fy * sy + scy, cv2.INTER_LINEAR)


def test_undistorted_euroc_frames_are_the_generators_pinhole_frames(euroc):
    mav0 = euroc[0]
    scene = mav0.parent.parent / "scene"
    pinhole_K = [yaml.safe_load((scene / "camera.yaml").read_text())[k] for k in ("fx", "fy", "cx", "cy")]
    ds = open_dataset(mav0, size=None)
    np.testing.assert_allclose(ds.distortion.coefficients, EUROC_DISTORTION)
    raw = open_dataset(mav0, size=None, distortion=[0, 0, 0, 0])            # the frames as recorded
    assert raw.camera.intrinsics == EUROC_K
    for index in (1, 4):
        generated = from_pixels(cv2.imread(str(sorted((scene / "rgb").iterdir())[index]), cv2.IMREAD_GRAYSCALE))
        undistorted = np.abs(ds[index].image[..., 0] - pinhole_view(generated, pinhole_K, ds.camera)).mean()
        recorded = np.abs(raw[index].image[..., 0] - pinhole_view(generated, pinhole_K, raw.camera)).mean()
        assert undistorted < 0.008 and recorded > 5 * undistorted, (undistorted, recorded)


@pytest.mark.parametrize("edit, message", [
    (lambda m: (m / "cam0" / "data.csv").write_text((m / "cam0" / "data.csv").read_text()[:-14]),
     "cam0/data.csv:7: no image"),
    (lambda m: (m / "cam0" / "data.csv").write_text((m / "cam0" / "data.csv").read_text()[:-30]),
     "cam0/data.csv:7: expected 'timestamp [ns],filename'"),
    (lambda m: (m / "cam0" / "sensor.yaml").write_text("intrinsics: [1, 2, 3]\n"),
     "sensor.yaml: intrinsics: expected 4"),
    (lambda m: (m / "cam0" / "sensor.yaml").unlink(), "cam0/sensor.yaml: no such file"),
    (lambda m: (m / "state_groundtruth_estimate0" / "data.csv").write_text("1,2,3,4,5,6,7,x\n"),
     "state_groundtruth_estimate0/data.csv:1: expected 'timestamp [ns], p_x"),
])
def test_bad_euroc_input_names_the_file_and_field(euroc, tmp_path, edit, message):
    mav0 = shutil.copytree(euroc[0], tmp_path / "mav0")
    edit(mav0)
    with pytest.raises(DatasetError) as error:
        open_dataset(mav0)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_an_equidistant_sensor_is_a_fisheye(euroc, tmp_path):
    """TUM-VI's ASL exports describe their fisheye lenses as Kalibr does."""
    mav0 = shutil.copytree(euroc[0], tmp_path / "mav0")
    sensor = mav0 / "cam0" / "sensor.yaml"
    sensor.write_text(sensor.read_text().replace("radial-tangential", "equidistant"))
    ds = open_dataset(mav0, size=None)
    assert ds.distortion.model == "fisheye" and ds.distortion.coefficients.tolist() == EUROC_DISTORTION


def test_data_camera_is_for_euroc_only(tmp_path):
    with pytest.raises(DatasetError, match="data.camera is for euroc datasets, not synthetic"):
        open_dataset(generate(tmp_path / "scene", frames=2, size=(16, 12)), camera="cam1")


def test_a_euroc_run_tracks_as_the_folder_of_its_undistorted_frames(tmp_path):
    """`fgslam run --tracking-only` on the sequence and on a folder of the frames the reader undistorts: the same
    ATE (within 10%) against the generator's camera poses, which the sequence's own GT (the body's, through T_BS)
    is. The reference is the reader's frames, not the generator's: those are another camera (fx 112 against the
    undistorted 137), which tracks to another ATE (30 frames: 2.29 cm against 1.83 cm)."""
    frames = 30
    mav0, stamps, T_WC = write_euroc(tmp_path, frames=frames)
    times, poses = track(mav0, tmp_path / "euroc")
    np.testing.assert_allclose(times, stamps * 1e-9, rtol=0, atol=1e-6)
    folder = write_folder(open_dataset(mav0, size=None), tmp_path / "undistorted")
    folder_times, folder_poses = track(folder, tmp_path / "folder")
    assert len(folder_poses) == len(poses) == frames
    with_gt = np.arange(1, frames)                  # the sequence's GT starts after its first frame
    expected = ate((with_gt, folder_poses[1:]), (with_gt, T_WC[1:]))["ate_rmse_m"]
    measured = json.loads((tmp_path / "euroc" / "metrics.json").read_text())
    assert abs(measured["ate_rmse_m"] - expected) <= 0.1 * expected
    assert expected < 0.1 * measured["ate_static_m"]            # and the run tracks at all

"""KITTI odometry layout: the reader against the hand-converted image folder of the shared snippet, and the
projection-matrix conventions (intrinsics, camera offsets, GT moved to another camera) on a small sequence."""
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import KITTI_SNIPPET, needs_kitti
from scipy.spatial.transform import Rotation

from fgslam.config import load_config
from fgslam.data import DatasetError, detect_kind, open_dataset

# P2 of KITTI sequences 04-12 (the colour camera beside the snippet's grey one)
P2_04_12 = ("7.070912e+02 0.000000e+00 6.018873e+02 4.688783e+01 0.000000e+00 7.070912e+02 1.831104e+02 "
            "1.178601e-01 0.000000e+00 0.000000e+00 1.000000e+00 6.203223e-03")


def kitti_times(count: int) -> np.ndarray:
    """10 Hz with the few-ms jitter of KITTI's times.txt, as it writes them (%e)."""
    jitter = np.random.default_rng(5).uniform(-0.003, 0.003, count)
    return np.array([float(f"{t:e}") for t in 0.1036 * np.arange(count) + np.r_[0.0, jitter[1:]]])


def snippet_as_kitti(root: Path) -> tuple[Path, np.ndarray]:
    """``dataset/sequences/05`` and ``dataset/poses/05.txt`` as the benchmark ships them, from the snippet's
    files (its calib.txt rows P0 and P1 without labels, its poses.txt unchanged)."""
    sequence = root / "dataset" / "sequences" / "05"
    (sequence / "image_0").mkdir(parents=True)
    images = sorted((KITTI_SNIPPET / "image_l").glob("*.png"))
    for image in images:
        (sequence / "image_0" / image.name).symlink_to(image)
    rows = (KITTI_SNIPPET / "calib.txt").read_text().splitlines()
    (sequence / "calib.txt").write_text("".join(f"P{n}: {row}\n" for n, row in enumerate(rows)) + f"P2: {P2_04_12}\n")
    times = kitti_times(len(images))
    (sequence / "times.txt").write_text("".join(f"{t:e}\n" for t in times))
    (root / "dataset" / "poses").mkdir()
    (root / "dataset" / "poses" / "05.txt").write_text((KITTI_SNIPPET / "poses.txt").read_text())
    return sequence, times


@needs_kitti
def test_a_kitti_sequence_reads_as_its_hand_converted_image_folder(tmp_path):
    sequence, times = snippet_as_kitti(tmp_path)
    folder = open_dataset(KITTI_SNIPPET / "image_l", kind="folder", size=None,
                          intrinsics=load_config("kitti")["data"]["intrinsics"],
                          groundtruth=KITTI_SNIPPET / "groundtruth_tum.txt")
    assert len(folder) == folder.frames_with_gt_pose == 51
    for path in (sequence, sequence / "image_0"):
        kitti = open_dataset(path, size=None)
        assert kitti.kind == "kitti" and kitti.name == "kitti-05-image_0"
        assert kitti.camera == folder.camera                       # calib.txt's P0 = kitti.yaml's intrinsics
        np.testing.assert_array_equal(kitti.timestamps, times)    # seconds of times.txt, frame numbers in the folder
        np.testing.assert_allclose(kitti.gt_poses(), folder.gt_poses(), rtol=0, atol=1e-6)
        for index in range(0, len(folder), 1 if path == sequence else 10):
            np.testing.assert_array_equal(kitti[index].image, folder[index].image)


def write_sequence(root: Path, frames: int = 4) -> tuple[Path, np.ndarray, dict]:
    """A small KITTI sequence: grey image_0 and colour image_2 frames, calib.txt with labelled P0-P3 and Tr,
    times.txt and poses/NN.txt of random left-camera poses."""
    sequence = root / "sequences" / "07"
    rng = np.random.default_rng(2)
    for camera in ("image_0", "image_2"):
        (sequence / camera).mkdir(parents=True)
        for n in range(frames):
            image = rng.integers(0, 255, (12, 16) if camera == "image_0" else (12, 16, 3), dtype=np.uint8)
            cv2.imwrite(str(sequence / camera / f"{n:06d}.png"), image)
    projections = {"P0": [[20, 0, 7.5, 0], [0, 21, 5.5, 0], [0, 0, 1, 0]],
                   "P1": [[20, 0, 7.5, -10.8], [0, 21, 5.5, 0], [0, 0, 1, 0]],
                   "P2": [[22, 0, 8.0, 1.3], [0, 23, 6.0, 0.1], [0, 0, 1, 0.006]],
                   "P3": [[22, 0, 8.0, -10.6], [0, 23, 6.0, 0.2], [0, 0, 1, 0.004]],
                   "Tr": [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, -0.3]]}
    (sequence / "calib.txt").write_text("".join(f"{label}: " + " ".join(f"{v:e}" for v in np.ravel(matrix)) + "\n"
                                                for label, matrix in projections.items()))
    (sequence / "times.txt").write_text("".join(f"{t:e}\n" for t in kitti_times(frames)))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = Rotation.random(frames, random_state=4).as_matrix()
    poses[:, :3, 3] = rng.normal(0, 2, (frames, 3))
    (root / "poses").mkdir()
    np.savetxt(root / "poses" / "07.txt", poses[:, :3].reshape(frames, 12), fmt="%.12e")
    return sequence, poses, {label: np.array(matrix, float) for label, matrix in projections.items()}


def test_each_camera_is_its_projection_matrix_and_its_gt_moves_with_it(tmp_path):
    sequence, poses, projections = write_sequence(tmp_path)
    left = open_dataset(sequence, size=None)
    assert detect_kind(sequence) == detect_kind(sequence / "image_2") == "kitti" and left.name == "kitti-07-image_0"
    assert left.camera.intrinsics == (20, 21, 7.5, 5.5) and left.distortion is None
    np.testing.assert_allclose(left.gt_poses(), poses, atol=1e-12)
    colour = open_dataset(sequence / "image_2", size=None, frames="1:4")
    assert colour.camera.intrinsics == (22, 23, 8.0, 6.0) and len(colour) == 3
    assert colour[0].image.shape == (12, 16, 3) and colour[0].image.std() > 0.1
    # KITTI's P2 projects points in the left camera's frame: the reader's image_2 pose must project them alike.
    points = np.random.default_rng(1).normal(0, 1, (20, 3)) + [0, 0, 6]        # left-camera coordinates
    for index, pose in enumerate(colour.gt_poses()):
        world = points @ poses[index + 1][:3, :3].T + poses[index + 1][:3, 3]
        in_camera = (world - pose[:3, 3]) @ pose[:3, :3]
        ours = in_camera @ colour.camera.K.T
        kitti = np.c_[points, np.ones(len(points))] @ projections["P2"].T
        np.testing.assert_allclose(ours[:, :2] / ours[:, 2:], kitti[:, :2] / kitti[:, 2:], atol=1e-9)


def test_kitti_ground_truth_from_beside_the_sequences_or_from_data_groundtruth(tmp_path):
    sequence, poses, _ = write_sequence(tmp_path)
    moved = tmp_path / "elsewhere.txt"
    (tmp_path / "poses" / "07.txt").rename(moved)
    assert not open_dataset(sequence, size=None).has_gt_pose
    given = open_dataset(sequence / "image_0", size=None, groundtruth=moved)
    np.testing.assert_allclose(given.gt_poses(), poses, atol=1e-12)
    assert open_dataset(sequence, size=None, intrinsics=[30, 30, 7.5, 5.5]).camera.fx == 30    # data.intrinsics wins


@pytest.mark.parametrize("edit, message", [
    (lambda s: (s / "calib.txt").unlink(), "calib.txt: no such file"),
    (lambda s: (s / "calib.txt").write_text("P0: 1 2 3\n"), "calib.txt:1: expected 'Pn: 12 numbers'"),
    (lambda s: (s / "calib.txt").write_text("P1: " + " ".join(["1"] * 12) + "\n"), "calib.txt: no P0 row"),
    (lambda s: (s / "times.txt").write_text("0.0\n0.1\n"), "times.txt: 2 timestamps for the 4 images"),
    (lambda s: (s / "times.txt").write_text("0.0\n0.2\n0.1\n0.3\n"), "times.txt:3: timestamp"),
    (lambda s: (s.parent.parent / "poses" / "07.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n"),
     "07.txt: 1 poses for 4 frames"),
])
def test_bad_kitti_input_names_the_file_and_field(tmp_path, edit, message):
    sequence, _, _ = write_sequence(tmp_path)
    edit(sequence)
    with pytest.raises(DatasetError) as error:
        open_dataset(sequence)
    assert message in str(error.value) and "\n" not in str(error.value)

"""Evaluation harness: ATE against evo's CLI and known answers, image, depth and mesh metrics."""

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from conftest import OFFICE_MESH, TUM_SHARED, needs_office_mesh, needs_tum_shared, tum_sources
from scipy.spatial.transform import Rotation

from fgslam.eval import depth, image, mesh, trajectory
from fgslam.geometry import Sim3

EVO_APE = Path(sys.executable).parent / "evo_ape"


# ---------------------------------------------------------------- trajectories

def poses_from(positions, rotations):
    poses = np.tile(np.eye(4), (len(positions), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = positions
    return poses


def write_tum(path, stamps, poses):
    quat = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x y z w, TUM's order
    rows = np.column_stack([stamps, poses[:, :3, 3], quat])
    np.savetxt(path, rows, fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")
    return path


def rgb_stamps(tum):
    return np.array([float(line.split()[0]) for line in (tum / "rgb.txt").read_text().splitlines()
                     if line and not line.startswith("#")])


def smooth_gt(n=300):
    """A 2 m wide looping path with turning and pitching camera, 30 Hz."""
    s = np.linspace(0, 2 * np.pi, n)
    positions = np.column_stack([np.cos(s), 0.6 * np.sin(2 * s), 0.3 * s])
    rotations = Rotation.from_euler("zyx", np.column_stack([s, 0.3 * np.sin(3 * s), 0.2 * s])).as_matrix()
    return 100.0 + np.arange(n) / 30.0, poses_from(positions, rotations)


def sim3_of_gt_with_noise(gt_poses, rng, noise_rms_m, rot_noise_deg):
    """Estimate = known Sim(3) of (GT + position noise of exactly `noise_rms_m` RMS, rotations off by
    exactly `rot_noise_deg` each), so alignment must recover the Sim(3) and report the noise."""
    noise = rng.normal(size=(len(gt_poses), 3))
    noise *= noise_rms_m / np.sqrt(np.mean(np.sum(noise**2, axis=1)))
    axes = rng.normal(size=(len(gt_poses), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    rot_noise = Rotation.from_rotvec(np.deg2rad(rot_noise_deg) * axes).as_matrix()
    noisy = poses_from(gt_poses[:, :3, 3] + noise, gt_poses[:, :3, :3] @ rot_noise)
    known = Sim3(Rotation.from_euler("xyz", [20, -35, 110], degrees=True).as_matrix(), np.array([3.0, -1.0, 0.5]),
                 0.37)
    return known.apply_poses(noisy), known


def evo_cli_stats(gt_file, est_file, *flags):
    out = est_file.parent / f"evo{'_'.join(flags)}.zip"   # beside the estimate (tmp_path), never in the data
    subprocess.run([str(EVO_APE), "tum", str(gt_file), str(est_file), "--t_max_diff", "0.02", "--no_warnings",
                    "--save_results", str(out), *flags], check=True, capture_output=True)
    with zipfile.ZipFile(out) as z:
        return json.loads(z.read("stats.json"))


def test_known_sim3_and_noise_are_recovered():
    stamps, gt = smooth_gt()
    est, known = sim3_of_gt_with_noise(gt, np.random.default_rng(0), noise_rms_m=0.02, rot_noise_deg=1.0)
    result = trajectory.ate((stamps, est), (stamps, gt))
    # Umeyama absorbs a sliver of the noise (7 parameters for 900 coordinates).
    assert result["ate_rmse_m"] == pytest.approx(0.02, rel=0.02)
    assert result["ate_rmse_m"] <= 0.02
    assert result["scale"] == pytest.approx(1 / known.scale, rel=0.01)
    assert result["are_rmse_deg"] == pytest.approx(1.0, abs=0.05)
    assert result["num_pairs"] == len(stamps)
    # SE(3) alignment cannot undo the scale, so it is far worse; no alignment is worse still.
    assert trajectory.ate((stamps, est), (stamps, gt), align="se3")["ate_rmse_m"] > 10 * result["ate_rmse_m"]
    assert trajectory.ate((stamps, est), (stamps, gt), align="none")["ate_rmse_m"] > 1.0


def test_aligned_trajectories_reproduce_the_ate():
    stamps, gt = smooth_gt()
    est, known = sim3_of_gt_with_noise(gt, np.random.default_rng(1), noise_rms_m=0.01, rot_noise_deg=0.0)
    aligned = trajectory.align_trajectories((stamps, est), (stamps, gt))
    np.testing.assert_allclose(aligned.alignment.rotation, known.rotation.T, atol=1e-3)
    np.testing.assert_allclose(aligned.alignment.apply_poses(est), aligned.est_poses)
    errors = np.linalg.norm(aligned.est_poses[:, :3, 3] - aligned.gt_poses[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(errors**2)) == pytest.approx(trajectory.ate((stamps, est), (stamps, gt))["ate_rmse_m"])


@pytest.mark.parametrize("tum, frames", tum_sources((8,), (200,)))
@pytest.mark.parametrize("align, flags", [("sim3", ("--align", "--correct_scale")), ("se3", ("--align",))])
def test_equals_evo_cli_on_real_tum_timestamps(tmp_path, align, flags, tum, frames):
    """GT at 100 Hz against an estimate at the camera's rgb.txt timestamps: association included."""
    gt_file = tum / "groundtruth.txt"
    gt_traj = trajectory.load_trajectory(gt_file)
    nearest = np.abs(gt_traj.timestamps[None, :] - rgb_stamps(tum)[:, None]).argmin(axis=1)
    est, _ = sim3_of_gt_with_noise(np.array(gt_traj.poses_se3)[nearest], np.random.default_rng(2), 0.01, 2.0)
    est_file = write_tum(tmp_path / "est.txt", rgb_stamps(tum), est)

    ours = trajectory.ate(est_file, gt_file, align=align)
    evo_trans = evo_cli_stats(gt_file, est_file, *flags)
    evo_rot = evo_cli_stats(gt_file, est_file, *flags, "-r", "angle_deg")
    assert ours["ate_rmse_m"] == pytest.approx(evo_trans["rmse"], rel=1e-9)
    assert ours["ate_mean_m"] == pytest.approx(evo_trans["mean"], rel=1e-9)
    assert ours["ate_median_m"] == pytest.approx(evo_trans["median"], rel=1e-9)
    assert ours["are_rmse_deg"] == pytest.approx(evo_rot["rmse"], rel=1e-9)
    assert ours["num_pairs"] == frames


# GT positions' RMS about their centroid at the frames (nearest GT sample): 0.697 cm on frames 0-7, 4.435 on 0-199
@pytest.mark.parametrize("tum, frames, static_cm", tum_sources((8, 0.70), (200, 4.44)))
def test_motionless_estimate_scores_exactly_the_static_baseline_on_tum(tum, frames, static_cm):
    stamps = rgb_stamps(tum)
    still = np.tile(np.eye(4), (len(stamps), 1, 1))
    still[:, :3, 3] = [0.3, -2.0, 5.0]
    for align in ("sim3", "se3"):
        result = trajectory.ate((stamps, still), tum / "groundtruth.txt", align=align)
        assert result["num_pairs"] == frames
        assert round(result["ate_static_m"] * 100, 2) == static_cm
        assert result["ate_rmse_m"] == pytest.approx(result["ate_static_m"], rel=1e-12)
    assert result["scale"] == 1.0
    assert trajectory.ate((stamps, still), tum / "groundtruth.txt")["scale"] is None
    # Without alignment the fixed camera sits far from the GT path and scores worse than the baseline.
    unaligned = trajectory.ate((stamps, still), tum / "groundtruth.txt", align="none")
    assert unaligned["ate_rmse_m"] > unaligned["ate_static_m"]


def test_rotation_only_estimate_gets_the_static_ate_and_its_true_rotation_error():
    """fr1/rpy is rotation-dominant: an estimate with perfect (rotated) orientations and no translation
    must score the static ATE and zero rotation error."""
    stamps, gt = smooth_gt()
    frame = Rotation.from_euler("xyz", [10, 50, -80], degrees=True).as_matrix()
    est = poses_from(np.zeros((len(gt), 3)), frame @ gt[:, :3, :3])
    result = trajectory.ate((stamps, est), (stamps, gt))
    assert result["ate_rmse_m"] == pytest.approx(trajectory.static_baseline(gt[:, :3, 3]), rel=1e-12)
    assert result["are_rmse_deg"] == pytest.approx(0.0, abs=1e-5)


def test_trajectory_bad_input_is_named(tmp_path):
    stamps, gt = smooth_gt(10)
    with pytest.raises(FileNotFoundError, match="missing.txt"):
        trajectory.ate(tmp_path / "missing.txt", (stamps, gt))
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 2.0 3.0\n")
    with pytest.raises(ValueError, match="bad.txt"):
        trajectory.ate(bad, (stamps, gt))
    with pytest.raises(ValueError, match="within 0.02 s"):
        trajectory.ate((stamps + 50.0, gt), (stamps, gt))
    with pytest.raises(ValueError, match="align"):
        trajectory.ate((stamps, gt), (stamps, gt), align="affine")
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        trajectory.ate((stamps, gt[:, :3]), (stamps, gt))
    line = poses_from(np.column_stack([stamps, 0 * stamps, 0 * stamps]), gt[:, :3, :3])
    with pytest.raises(ValueError, match="collinear") as raised:  # evo's Umeyama has no unique rotation for a line
        trajectory.ate((stamps, line), (stamps, gt))
    assert "one clock" not in str(raised.value)           # every pose matched: no hint about the clocks
    # Two of the estimate's stamps meet GT's (another clock): two positions always lie on a line.
    other_clock = np.concatenate([stamps[:2], stamps[2:] + 1000.0])
    with pytest.raises(ValueError, match=f"only 2 of {len(stamps)} estimated poses .* one clock"):
        trajectory.ate((other_clock, gt), (stamps, gt))


# ---------------------------------------------------------------- images

def test_psnr_identical_and_known_noise():
    gt = np.full((48, 64, 3), 0.5, dtype=np.float32)
    assert image.psnr(gt, gt) == float("inf")
    checker = np.indices(gt.shape[:2]).sum(axis=0) % 2 * 2 - 1  # +-1 pattern
    pred = gt + 0.1 * checker[..., None]  # MSE exactly 0.01 -> 20 dB
    assert image.psnr(pred, gt) == pytest.approx(20.0, abs=1e-6)


def test_ssim_identical_constant_pair_and_ordering():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.2, 0.8, size=(64, 80, 3))
    assert image.ssim(gt, gt) == pytest.approx(1.0)
    # Constant images have no structure: SSIM is the luminance term (2ab + C1) / (a^2 + b^2 + C1).
    c1 = 0.01**2
    expected = (2 * 0.4 * 0.6 + c1) / (0.4**2 + 0.6**2 + c1)
    assert image.ssim(np.full((32, 32, 3), 0.4), np.full((32, 32, 3), 0.6)) == pytest.approx(expected, rel=1e-6)
    slightly = np.clip(gt + rng.normal(0, 0.02, gt.shape), 0, 1)
    badly = np.clip(gt + rng.normal(0, 0.2, gt.shape), 0, 1)
    assert 1.0 > image.ssim(slightly, gt) > image.ssim(badly, gt)


def test_lpips_is_a_number_or_none_with_a_reason():
    gt = np.random.default_rng(0).uniform(size=(64, 64, 3)).astype(np.float32)
    value, reason = image.lpips_or_none(gt, gt)
    if image.lpips_unavailable_reason() is None:
        assert reason is None and value == pytest.approx(0.0, abs=1e-6)
    else:  # this machine: no lpips / torchvision / AlexNet weights offline
        assert value is None and isinstance(reason, str) and reason


def test_image_bad_input():
    with pytest.raises(ValueError, match="same size"):
        image.psnr(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        image.ssim(np.full((16, 16, 3), 1.5), np.zeros((16, 16, 3)))


# ---------------------------------------------------------------- depth

def test_depth_l1_with_scale():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 4.0, size=(30, 40))
    gt[:5] = 0.0  # no GT reading: ignored whatever the estimate says
    est = gt / 2.5 + 0.04
    est[:5] = 123.0
    assert depth.depth_l1(est, gt, scale=2.5) == pytest.approx(0.1)
    valid = gt > 0
    holes = est.copy()
    holes[10, :] = 0.0  # an empty render pixel is charged the full GT depth
    expected = (0.1 * (valid.sum() - 40) + gt[10].sum()) / valid.sum()
    assert depth.depth_l1(holes, gt, scale=2.5) == pytest.approx(expected)


def test_scale_and_shift_fits_recover_known_values():
    rng = np.random.default_rng(1)
    gt = rng.uniform(0.5, 4.0, size=(30, 40))
    assert depth.fit_scale(gt / 3.0, gt) == pytest.approx(3.0)
    disparity = 1.0 / gt
    s, t = depth.fit_scale_shift((disparity - 0.2) / 0.7, disparity)
    assert (s, t) == (pytest.approx(0.7), pytest.approx(0.2))
    mask = np.zeros_like(gt, dtype=bool)
    with pytest.raises(ValueError, match="mask empty"):
        depth.fit_scale(gt, gt, mask)
    with pytest.raises(ValueError, match="no valid pixel"):
        depth.depth_l1(gt, np.zeros_like(gt))


# ---------------------------------------------------------------- meshes

@pytest.fixture(scope="module")
def office():
    if not OFFICE_MESH.is_file():
        pytest.skip(needs_office_mesh.kwargs["reason"])
    gt = mesh.load_mesh(OFFICE_MESH)
    gt.compute_vertex_normals()
    gt.compute_triangle_normals()
    return gt


def moved_copy(gt, vertices):
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), gt.triangles)


def face_areas(m):
    tri = np.asarray(m.vertices)[np.asarray(m.triangles)]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def test_mesh_against_itself_is_zero(office):
    result = mesh.mesh_metrics(OFFICE_MESH, OFFICE_MESH)
    assert result["mesh_acc_m"] < 1e-6 and result["mesh_comp_m"] < 1e-6
    assert result["mesh_comp_ratio"] == 1.0


def test_mesh_offset_by_1cm_along_normals_is_1cm(office):
    """Every surface point of the copy lies 1 cm from the original (short of sharp edges, where averaged
    vertex normals offset less): accuracy and completion both read 1 cm within 1 mm."""
    vertices = np.asarray(office.vertices) + 0.01 * np.asarray(office.vertex_normals)
    result = mesh.mesh_metrics(moved_copy(office, vertices), office)
    assert result["mesh_acc_m"] == pytest.approx(0.01, abs=1e-3)
    assert result["mesh_comp_m"] == pytest.approx(0.01, abs=1e-3)
    assert result["mesh_comp_ratio"] == 1.0


def test_mesh_translated_1cm_measures_the_surface_distance(office):
    """A rigid 1 cm move leaves surfaces parallel to it in place: the honest accuracy is the area mean
    of |n . shift| (floor and tables move, walls slide along themselves), not 1 cm."""
    shift = np.array([0.0, 0.0, 0.01])
    areas = face_areas(office)
    expected = np.sum(areas * np.abs(np.asarray(office.triangle_normals) @ shift)) / areas.sum()
    result = mesh.mesh_metrics(moved_copy(office, np.asarray(office.vertices) + shift), office)
    assert 0.002 < expected < 0.008
    assert result["mesh_acc_m"] == pytest.approx(expected, abs=3e-4)
    assert result["mesh_comp_m"] == pytest.approx(expected, abs=3e-4)


def test_half_a_mesh_is_accurate_but_half_complete(office):
    tri = np.asarray(office.vertices)[np.asarray(office.triangles)]
    centres_x = tri.mean(axis=1)[:, 0]
    keep = centres_x < np.median(centres_x)
    half = moved_copy(office, np.asarray(office.vertices))
    half.triangles = o3d.utility.Vector3iVector(np.asarray(office.triangles)[keep])
    areas = face_areas(office)
    kept_fraction = areas[keep].sum() / areas.sum()
    result = mesh.mesh_metrics(half, office)
    assert result["mesh_acc_m"] < 1e-6
    # GT points in the removed half count as complete only within 5 cm of the kept half's border.
    assert kept_fraction <= result["mesh_comp_ratio"] < kept_fraction + 0.03
    assert result["mesh_comp_m"] > 0.3


def test_mesh_bad_input(tmp_path):
    gt = tmp_path / "box.ply"      # any valid GT mesh: the errors are about the prediction
    assert o3d.io.write_triangle_mesh(str(gt), o3d.geometry.TriangleMesh.create_box())
    with pytest.raises(FileNotFoundError, match="nothing.ply"):
        mesh.mesh_metrics(tmp_path / "nothing.ply", gt)
    with pytest.raises(ValueError, match="predicted mesh"):
        mesh.mesh_metrics(o3d.geometry.TriangleMesh(), gt)


def test_orientation_error_is_independent_of_the_world_rotation():
    from scipy.spatial.transform import Rotation

    from fgslam.eval.trajectory import orientation_error_deg

    rng = np.random.default_rng(3)
    gt = np.tile(np.eye(4), (50, 1, 1))
    gt[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.3, size=(50, 3))).as_matrix()
    noise = Rotation.from_rotvec(rng.normal(size=(50, 3)) * np.radians(1.0) / np.sqrt(3)).as_matrix()
    world = Rotation.from_rotvec([0.4, -1.0, 0.2]).as_matrix()
    est = gt.copy()
    est[:, :3, :3] = world @ gt[:, :3, :3] @ noise
    err = orientation_error_deg(est, gt)
    assert err == pytest.approx(1.0, abs=0.15)
    assert orientation_error_deg(gt, gt) == pytest.approx(0.0, abs=1e-6)


# ---------------------------------------------------------------- relative errors

EVO_RPE = Path(sys.executable).parent / "evo_rpe"


def evo_rpe_rmse(gt_file, est_file, delta, relation):
    """`evo_rpe ... --align --correct_scale --all_pairs`: the figure our RPE must equal."""
    out = est_file.parent / f"rpe_{delta}_{relation}.zip"
    subprocess.run([str(EVO_RPE), "tum", str(gt_file), str(est_file), "--t_max_diff", "0.02", "--no_warnings",
                    "--align", "--correct_scale", "--all_pairs", "--delta", str(delta), "--delta_unit", "f",
                    "-r", relation, "--save_results", str(out)], check=True, capture_output=True)
    with zipfile.ZipFile(out) as z:
        return json.loads(z.read("stats.json"))["rmse"]


@pytest.mark.parametrize("source", ["synthetic", pytest.param("tum", marks=needs_tum_shared)])
def test_rpe_equals_evo_rpe(tmp_path, source):
    """RPE over 1 s (30 frames at 30 Hz) and over one frame, against evo_rpe's CLI on the same files."""
    from fgslam.eval.relative import relative_errors, rpe_delta_frames

    if source == "tum":
        gt_file = TUM_SHARED / "groundtruth.txt"
        gt_traj = trajectory.load_trajectory(gt_file)
        stamps = rgb_stamps(TUM_SHARED)
        gt_poses = np.array(gt_traj.poses_se3)[np.abs(gt_traj.timestamps[None, :] - stamps[:, None]).argmin(axis=1)]
    else:
        stamps, gt_poses = smooth_gt()
        gt_file = write_tum(tmp_path / "gt.txt", stamps, gt_poses)
    est, _ = sim3_of_gt_with_noise(gt_poses, np.random.default_rng(4), 0.01, 1.0)
    est_file = write_tum(tmp_path / "est.txt", stamps, est)
    aligned = trajectory.align_trajectories(est_file, gt_file)
    ours, reasons = relative_errors(aligned)
    assert reasons == {}
    delta = rpe_delta_frames(aligned.timestamps)
    assert delta == 30
    assert ours["rpe_trans_m_s"] == pytest.approx(evo_rpe_rmse(gt_file, est_file, delta, "trans_part"), rel=1e-9)
    assert ours["rpe_rot_deg_s"] == pytest.approx(evo_rpe_rmse(gt_file, est_file, delta, "angle_deg"), rel=1e-9)
    assert ours["rpe_frame_trans_m"] == pytest.approx(evo_rpe_rmse(gt_file, est_file, 1, "trans_part"), rel=1e-9)


def test_jitter_ratio_measures_white_position_noise():
    """A Sim(3) copy of GT has ratio 1; white noise of sigma per axis adds 6 sigma^2 per axis to the second
    difference's mean square (coefficients 1, -2, 1)."""
    from fgslam.eval.relative import relative_errors, second_difference_rms

    stamps, gt = smooth_gt()
    exact, _ = sim3_of_gt_with_noise(gt, np.random.default_rng(5), 0.0, 0.0)
    assert relative_errors(trajectory.align_trajectories((stamps, exact), (stamps, gt)))[0]["jitter_ratio"] == \
        pytest.approx(1.0, abs=1e-9)
    sigma = 0.002
    noisy = gt.copy()
    noisy[:, :3, 3] += np.random.default_rng(6).normal(scale=sigma, size=(len(gt), 3))
    values, _ = relative_errors(trajectory.align_trajectories((stamps, noisy), (stamps, gt)))
    gt_rms = second_difference_rms(gt[:, :3, 3])
    expected = np.sqrt(gt_rms**2 + 18 * sigma**2) / gt_rms
    assert values["jitter_ratio"] == pytest.approx(expected, rel=0.1)
    assert values["jitter_ratio"] > 5


def test_relative_errors_null_on_short_trajectories():
    from fgslam.eval.relative import relative_errors

    stamps, gt = smooth_gt(20)
    values, reasons = relative_errors(trajectory.align_trajectories((stamps, gt), (stamps, gt)))
    assert values["rpe_trans_m_s"] is None and "less than 1 s" in reasons["rpe_trans_m_s"]
    assert values["rpe_frame_trans_m"] == pytest.approx(0.0, abs=1e-12)
    assert values["jitter_ratio"] == pytest.approx(1.0, abs=1e-9)

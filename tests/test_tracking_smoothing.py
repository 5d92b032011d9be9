"""The per-frame pose solve: noise levels from the poses alone, smoothing that keeps the path, own footage."""
import gtsam
import numpy as np
import pytest

from fgslam.eval.relative import relative_errors
from fgslam.eval.trajectory import align_trajectories, orientation_error_deg
from fgslam.tracking.smoothing import MotionNoise, moment_noise, smooth_poses

N, DT = 240, 1 / 30


def handheld_path(seed=0):
    """A camera turning and walking smoothly (about 0.4 m and 60 degrees in 8 s), as T_wc at 30 Hz."""
    t = np.arange(N) * DT
    rng = np.random.default_rng(seed)
    phases = rng.uniform(0, 2 * np.pi, 6)
    twist = np.stack([a * np.sin(f * t + p) for a, f, p in zip([0.6, 0.4, 0.3, 0.08, 0.05, 0.06],
                                                              [1.1, 0.7, 1.6, 0.9, 1.3, 0.5], phases)], axis=1)
    poses = [gtsam.Pose3()]
    for xi in twist[:-1]:
        poses.append(poses[-1].compose(gtsam.Pose3.Expmap(xi * DT)))
    return t, np.stack([p.matrix() for p in poses])


def with_noise(poses, rot_sigma, trans_sigma, seed=1):
    rng = np.random.default_rng(seed)
    sigmas = np.array([rot_sigma] * 3 + [trans_sigma] * 3)
    return np.stack([(gtsam.Pose3(p) * gtsam.Pose3.Expmap(rng.normal(size=6) * sigmas)).matrix() for p in poses])


def test_moment_noise_recovers_white_measurement_noise():
    t, truth = handheld_path()
    noise = moment_noise(t, with_noise(truth, np.radians(0.2), 0.002))
    np.testing.assert_allclose(noise.measurement, [np.radians(0.2) ** 2, 0.002 ** 2], rtol=0.25)
    clean = moment_noise(t, truth)
    assert np.all(clean.measurement < 0.01 * noise.measurement)


def test_smoothing_removes_jitter_and_keeps_the_path():
    t, truth = handheld_path()
    measured = with_noise(truth, np.radians(0.2), 0.002)
    smoothed = smooth_poses(t, measured, np.ones(N, bool), moment_noise(t, measured))

    def scores(poses):
        aligned = align_trajectories((t, poses), (t, truth))
        errors = np.linalg.norm(aligned.est_poses[:, :3, 3] - truth[:, :3, 3], axis=1)
        return relative_errors(aligned)[0], np.sqrt(np.mean(errors ** 2)), orientation_error_deg(poses, truth)

    (before, ate_before, rot_before), (after, ate_after, rot_after) = scores(measured), scores(smoothed)
    assert before["jitter_ratio"] > 20 and after["jitter_ratio"] < 0.1 * before["jitter_ratio"]
    assert ate_after < 0.5 * ate_before and rot_after < 0.5 * rot_before
    assert after["rpe_rot_deg_s"] < before["rpe_rot_deg_s"] and after["rpe_trans_m_s"] < before["rpe_trans_m_s"]


def test_frames_without_measurement_follow_the_motion():
    """An untrackable frame (no prior) lands on the constant-velocity path of its neighbours."""
    t, truth = handheld_path()
    measured = truth.copy()
    measured[100] = np.eye(4)                     # its guess is far off; nothing measures it
    has = np.ones(N, bool)
    has[100] = False
    noise = MotionNoise(np.array([1e-10, 1e-10]), np.array([1.0, 1.0]))
    smoothed = smooth_poses(t, measured, has, noise)
    assert np.linalg.norm(smoothed[100, :3, 3] - truth[100, :3, 3]) < 1e-4
    assert orientation_error_deg(smoothed[99:102], truth[99:102]) < 0.01


def test_too_short_or_unordered_trajectories():
    t, truth = handheld_path()
    out = smooth_poses(t[:2], truth[:2], np.ones(2, bool), MotionNoise(np.ones(2), np.ones(2)))
    np.testing.assert_array_equal(out, truth[:2])
    with pytest.raises(ValueError, match="at least 3"):
        moment_noise(t[:2], truth[:2])
    assert np.all(np.isfinite(moment_noise(t[:3], truth[:3]).measurement))
    with pytest.raises(ValueError, match="increasing"):
        smooth_poses(np.zeros(3), truth[:3], np.ones(3, bool), MotionNoise(np.ones(2), np.ones(2)))


def test_own_footage_without_gt_gets_smooth_per_frame_poses(tmp_path):
    """An image folder (no GT: the noise levels come from the poses themselves): the smoothed per-frame
    poses jitter less than the one-by-one refinement, scored afterwards against the scene's GT."""
    import dataclasses
    import shutil

    import yaml

    from fgslam.config import CONFIG_DIR, load_config
    from fgslam.data import dataset_from_config
    from fgslam.data.synth import generate
    from fgslam.data.trajectory import read_tum_trajectory
    from fgslam.session import stream

    scene = generate(tmp_path / "scene", frames=40, size=(160, 120), seed=0)
    folder = tmp_path / "footage"
    shutil.copytree(scene / "rgb", folder)
    cam = yaml.safe_load((scene / "camera.yaml").read_text())
    cfg = load_config(CONFIG_DIR / "folder.yaml", [
        f"data.path={folder}", f"data.intrinsics=[{cam['fx']},{cam['fy']},{cam['cx']},{cam['cy']}]",
        "data.pixels=null", "data.size=null", "viz.rerun=off", "mapping.enabled=false"])
    dataset = dataset_from_config(cfg)
    assert not dataset.has_gt_pose
    tracker = stream(cfg, dataset).tracker
    smoothed = tracker.result().poses
    tracker.s = dataclasses.replace(tracker.s, nonkeyframes="refine")
    refined = tracker.result().poses
    _, gt = read_tum_trajectory(scene / "groundtruth.txt")
    frames = np.arange(len(gt), dtype=float)

    def jitter(poses):
        return relative_errors(align_trajectories((frames, poses), (frames, gt)))[0]["jitter_ratio"]

    print(f"jitter_ratio refine {jitter(refined):.2f}, smooth {jitter(smoothed):.2f}")
    assert jitter(smoothed) <= 2.0
    assert jitter(smoothed) < jitter(refined)

"""Runs from known poses (`tracking.source` gt | file): poses reproduced exactly, metric keyframe depths
from flow with those poses held, and clear errors for every kind of bad pose input."""
import shutil

import cv2
import numpy as np
import pytest

from factors.synthetic import make_window
from fgslam.cli import main
from fgslam.config import CONFIG_DIR, ConfigError, load_config
from fgslam.data import DatasetError, dataset_from_config
from fgslam.data.pose_source import given_poses
from fgslam.data.synth import generate
from fgslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from fgslam.graph import Edge, KeyframeGraph
from fgslam.session import Session
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.window import WindowOptimizer, WindowSettings

FRAMES = 20
QUICK = ["tracking.warmup=4", "viz.rerun=off", "mapping.enabled=false"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("posed") / "scene", frames=FRAMES, size=(128, 96), seed=1)


def session_run(scene, run_dir, *overrides):
    """Track every frame with the given overrides; returns the finished Session (outputs written)."""
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", QUICK + [f"data.path={scene}", f"out={run_dir}", *overrides])
    session = Session(cfg, dataset_from_config(cfg), run_dir, progress=False)
    session.process_frames()
    session.finish()
    return session


def observed_relative_depth_errors(session) -> list[float]:
    """Median |1/d - D_gt| / D_gt per keyframe on grid pixels with flow weight (no scale alignment)."""
    graph, errors = session.tracker.graph, []
    for kf in graph.keyframes:
        weight = sum(e.weight for (i, _), e in graph.edges.items() if i == kf.id)
        h, w = kf.disparity.shape
        gt = cv2.resize(session.dataset[kf.frame].depth, (w, h), interpolation=cv2.INTER_AREA)
        observed = (weight > 0.5) & (gt > 0)
        assert observed.mean() > 0.3, kf.id   # enough observed pixels for the median to mean something
        errors.append(float(np.median(np.abs(1.0 / kf.disparity - gt)[observed] / gt[observed])))
    return errors


@pytest.fixture(scope="module")
def gt_session(scene, tmp_path_factory):
    return session_run(scene, tmp_path_factory.mktemp("gt_run"), "tracking.source=gt")


def test_gt_source_reproduces_gt_poses_and_gives_metric_depths(gt_session):
    gt = gt_session.dataset.gt_poses()
    timestamps, poses = read_tum_trajectory(gt_session.run_dir / "trajectory.txt")
    np.testing.assert_allclose(timestamps, gt_session.dataset.timestamps, atol=1e-6)
    np.testing.assert_allclose(poses, gt, atol=1e-8)
    graph = gt_session.tracker.graph
    assert len(graph.keyframes) >= 5 and gt_session.backend is None
    for kf in graph.keyframes:       # held: neither the window nor the warm-up's scale normalisation moved them
        np.testing.assert_array_equal(kf.pose, gt[kf.frame])
    errors = observed_relative_depth_errors(gt_session)
    assert max(errors) < 0.1 and np.mean(errors) < 0.05, errors


def test_gt_source_with_a_mono_prior_still_holds_the_poses(scene, tmp_path):
    session = session_run(scene, tmp_path / "run", "tracking.source=gt", "mono.kind=simulated", "mono.cache=false")
    graph = session.tracker.graph
    gt = session.dataset.gt_poses()
    for kf in graph.keyframes:
        np.testing.assert_array_equal(kf.pose, gt[kf.frame])
    assert sum(kf.scale_shift is not None for kf in graph.keyframes) >= 3   # DSPO's second stage ran
    errors = observed_relative_depth_errors(session)
    assert max(errors) < 0.1 and np.mean(errors) < 0.05, errors


def test_file_source_associates_perturbed_timestamps(scene, gt_session, tmp_path):
    gt, times = gt_session.dataset.gt_poses(), gt_session.dataset.timestamps
    offsets = np.random.default_rng(0).uniform(-0.008, 0.008, len(times))   # within trajectory_max_diff
    write_tum_trajectory(tmp_path / "colmap.txt", times + offsets, gt)
    session = session_run(scene, tmp_path / "run", "tracking.source=file",
                          f"tracking.trajectory_file={tmp_path / 'colmap.txt'}")
    _, poses = read_tum_trajectory(session.run_dir / "trajectory.txt")
    np.testing.assert_allclose(poses, gt, atol=1e-8)
    np.testing.assert_allclose(session.tracker.graph.disparities, gt_session.tracker.graph.disparities, rtol=1e-5)


def test_depths_stage_solves_each_keyframe_exactly_and_rejects_only_the_unobserved_one():
    window = make_window(4, out_edges=2, shape=(24, 32))
    graph = KeyframeGraph(window.intrinsics)
    for k, pose in enumerate(window.poses):
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((24, 32, 3), np.float32),
                           pose=pose.matrix(), disparity=np.full(window.shape, 0.5))
    for i, edges in window.edges.items():
        for e in edges:
            graph.set_edge(Edge(i, e.j_key, e.target, e.weight[..., 0] * (i != 2)))   # keyframe 2 sees nothing
    poses = graph.poses.copy()
    settings = WindowSettings(alpha1=0.01, alpha2=1.0, robust=0.5, min_valid_fraction=0.2, max_cost_ratio=10.0)
    report = WindowOptimizer(settings).optimize(graph, [0, 1, 2, 3], {0}, "depths", iterations=1)
    assert not report.accepted and report.reason == "too few valid pixels in keyframe 2"
    np.testing.assert_array_equal(graph.poses, poses)
    np.testing.assert_array_equal(graph.keyframes[2].disparity, 0.5)
    for k in (0, 1, 3):
        observed = sum(e.weight[..., 0] for e in window.edges[k]) > 0
        np.testing.assert_allclose(graph.keyframes[k].disparity[observed], window.disparities[k][observed], rtol=1e-6)


@pytest.mark.parametrize("weight", [0.0, 2.0])
def test_posed_depth_prior_keeps_depths_that_the_parallax_cannot_measure(weight):
    """Two keyframes 0.1% of the depth apart with 0.3 px of flow noise: the flow says almost nothing
    about depth, so without a prior the solved depths follow the noise far off; the prior keeps them."""
    from fgslam.graph.grid import predict_targets
    rng = np.random.default_rng(0)
    intrinsics, shape, truth = (40.0, 40.0, 15.5, 11.5), (24, 32), np.full((24, 32), 0.5)
    poses = [np.eye(4), np.eye(4)]
    poses[1][0, 3] = 0.002
    graph = KeyframeGraph(intrinsics)
    for k, pose in enumerate(poses):
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros(shape + (3,), np.float32), pose=pose,
                           disparity=truth.copy())
    for i, j in ((0, 1), (1, 0)):
        target, _ = predict_targets(poses[i], poses[j], truth, intrinsics)
        graph.set_edge(Edge(i, j, target + 0.3 * rng.standard_normal(target.shape), np.ones(shape)))
    settings = WindowSettings(alpha1=0.01, alpha2=1.0, robust=0.5, min_valid_fraction=0.2, max_cost_ratio=10.0)
    WindowOptimizer(settings).optimize(graph, [0, 1], {0, 1}, "depths", iterations=1, depth_anchor=weight)
    error = np.median(np.abs(graph.keyframes[0].disparity / truth - 1.0))
    if weight:
        assert error < 0.05
    else:
        assert error > 0.3


# ------------------------------------------------------------------------------------------ errors

def tracking_section(**changes) -> TrackerSettings:
    section = dict(load_config(None)["tracking"])
    section.update(changes)
    return TrackerSettings.from_config(section)


@pytest.fixture(scope="module")
def dataset(scene):
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={scene}"])
    return dataset_from_config(cfg)


def test_slam_source_gives_no_poses_and_unknown_sources_are_named(dataset):
    assert given_poses(tracking_section(), dataset) is None
    with pytest.raises(ConfigError, match=r"tracking.source='colmap': expected one of slam \| gt \| file"):
        tracking_section(source="colmap")
    with pytest.raises(ConfigError, match="needs tracking.trajectory_file"):
        tracking_section(source="file")


def test_missing_and_malformed_trajectory_files_are_named(dataset, tmp_path):
    missing = tmp_path / "nope.txt"
    with pytest.raises(DatasetError, match=f"{missing}: no such trajectory file"):
        given_poses(tracking_section(source="file", trajectory_file=str(missing)), dataset)
    bad = tmp_path / "bad.txt"
    bad.write_text("# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match=f"{bad}:3: expected 8 numbers 'timestamp tx ty tz qx qy qz qw'"):
        given_poses(tracking_section(source="file", trajectory_file=str(bad)), dataset)


def test_frames_without_a_pose_in_the_file_are_named(dataset, tmp_path):
    keep = np.arange(len(dataset)) != 5
    path = write_tum_trajectory(tmp_path / "gap.txt", dataset.timestamps[keep], dataset.gt_poses()[keep])
    with pytest.raises(DatasetError, match=rf"{path}: 1 of {FRAMES} frames have no pose within "
                                           rf"tracking.trajectory_max_diff=0.02 s .*frames 5 \(t="):
        given_poses(tracking_section(source="file", trajectory_file=str(path)), dataset)


def test_gt_source_needs_gt_for_every_frame(scene, tmp_path):
    copy = tmp_path / "scene"
    shutil.copytree(scene, copy)
    lines = (copy / "groundtruth.txt").read_text().splitlines(keepends=True)
    data = [line for line in lines if not line.startswith("#")]
    (copy / "groundtruth.txt").write_text("".join(data[:3] + data[6:]))     # frames 3, 4, 5 lose their GT
    cfg = load_config(CONFIG_DIR / "synthetic.yaml", [f"data.path={copy}"])
    with pytest.raises(DatasetError, match=r"tracking.source=gt: dataset scene .* 3 of 20 frames have no GT pose: "
                                           r"frames 3 \(t=.*\), 4 .*, 5 "):
        given_poses(tracking_section(source="gt"), dataset_from_config(cfg))
    (copy / "groundtruth.txt").unlink()
    with pytest.raises(DatasetError, match=r"tracking.source=gt: dataset scene .* has no GT poses"):
        given_poses(tracking_section(source="gt"), dataset_from_config(cfg))


def test_cli_reports_a_bad_pose_source_in_one_line(scene, tmp_path, capsys):
    code = main(["run", "--config", str(CONFIG_DIR / "synthetic.yaml"), "--data", str(scene), "--out", str(tmp_path),
                 "--tracking-only", "tracking.source=file", f"tracking.trajectory_file={tmp_path / 'none.txt'}"])
    assert code == 2
    assert "no such trajectory file" in capsys.readouterr().err

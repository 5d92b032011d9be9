"""The Tracker end to end on a rendered slanted textured plane (exact GT), with and without a black frame."""
import math

import cv2
import numpy as np
import pytest

from fgslam.config import ConfigError, load_config
from fgslam.data.base import Frame
from fgslam.eval.trajectory import ate
from fgslam.flow.dis import DISFlow
from fgslam.tracking import Tracker, TrackerSettings

W, H = 160, 120
K = (120.0, 120.0, 79.5, 59.5)


def _texture(seed=0, size=1024):
    rng = np.random.default_rng(seed)
    tex = np.zeros((size, size, 3), np.float32)
    for cells, amp in ((16, 0.5), (64, 0.3), (256, 0.2)):
        noise = rng.random((cells, cells, 3)).astype(np.float32)
        tex += amp * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(tex, (0, 0), 1.5).clip(0, 1)


def _pose(k):
    yaw, pitch = 0.04 * math.sin(k / 6.0), 0.02 * math.sin(k / 9.0)
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    T = np.eye(4)
    T[:3, :3] = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    T[:3, 3] = (0.04 * k, 0.1 * math.sin(k / 8.0), 0.01 * k)
    return T


def _render(T, texture):
    """Camera T (camera-to-world) looking at the plane z = 2 + 0.3 x, textured over x, y in [-3, 3]."""
    fx, fy, cx, cy = K
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1) @ T[:3, :3].T
    t = T[:3, 3]
    s = (2.0 + 0.3 * t[0] - t[2]) / (rays[..., 2] - 0.3 * rays[..., 0])
    x, y = t[0] + s * rays[..., 0], t[1] + s * rays[..., 1]
    n = texture.shape[0]
    map_x = ((x + 3.0) / 6.0 * (n - 1)).astype(np.float32)
    map_y = ((y + 3.0) / 6.0 * (n - 1)).astype(np.float32)
    image = cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return image, s.astype(np.float32)       # camera rays have z = 1, so s is the depth


def _sequence(n=30, black=None):
    texture = _texture()
    frames = []
    for k in range(n):
        image, depth = _render(_pose(k), texture)
        if k == black:
            image = np.zeros_like(image)
        frames.append(Frame(index=k, timestamp=k / 30.0, image=image, depth=depth, pose=_pose(k)))
    return frames


def _settings(**changes):
    section = load_config()["tracking"]
    section.update(motion_threshold=1.0, warmup=4, window=6, radius=2, iterations=4, warmup_iterations=8,
                   refine_rounds=1, warmup_rounds=2)
    section.update(changes)
    return TrackerSettings.from_config(section)


def _track(frames, settings, prior=None):
    tracker = Tracker(K, settings, DISFlow(), prior=prior)
    for frame in frames:
        tracker.track(frame)
    return tracker.result()


def _ate(result, frames):
    gt = np.stack([f.pose for f in frames])
    return ate((result.timestamps, result.poses), (result.timestamps, gt), align="sim3")


@pytest.fixture(scope="module")
def clean_run():
    frames = _sequence()
    return frames, _track(frames, _settings())


def test_every_frame_gets_a_pose_and_the_trajectory_matches_gt(clean_run):
    frames, result = clean_run
    assert result.poses.shape == (len(frames), 4, 4) and np.all(np.isfinite(result.poses))
    np.testing.assert_array_equal(result.timestamps, [f.timestamp for f in frames])
    stats = _ate(result, frames)
    # The camera travels ~1.2 m; a static camera would score ate_static_m (~0.35 m).
    assert stats["ate_rmse_m"] < 0.01, stats
    # Orientation relative to the first frame is gauge-free (a Sim(3) fit to near-straight positions is not).
    gt = np.stack([f.pose for f in frames])
    rel_gt = np.linalg.inv(gt[0])[:3, :3] @ gt[:, :3, :3]
    rel_est = np.linalg.inv(result.poses[0])[:3, :3] @ result.poses[:, :3, :3]
    cos = (np.einsum("nij,nij->n", rel_gt, rel_est) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.3
    assert result.rejected == 0


def test_keyframes_and_graph_are_exposed_for_the_backend(clean_run):
    frames, result = clean_run
    kf = result.keyframe_indices
    assert kf[0] == 0 and np.all(np.diff(kf) > 0) and 6 <= len(kf) <= 15
    # The smoothed trajectory moves keyframe rows by its noise level only; the graph's poses stay as they are.
    assert np.abs(result.poses[kf] - result.keyframe_poses).max() < 0.05
    assert result.keyframe_disparities.shape == (len(kf), H // 8, W // 8)
    assert np.all(result.keyframe_disparities > 0)
    graph = result.graph
    np.testing.assert_array_equal(result.keyframe_poses, graph.poses)
    assert [k.frame for k in graph.keyframes] == list(kf)
    for k in graph.keyframes:                         # kept in 8 bits, within half a grey level of the frame
        assert k.pixels.dtype == np.uint8 and k.image.dtype == np.float32
        assert np.abs(k.image - frames[k.frame].image).max() <= 0.5 / 255 + 1e-6
    for n in range(1, len(kf)):                       # temporal edges both ways to the previous keyframe
        assert (n - 1, n) in graph.edges and (n, n - 1) in graph.edges
    edge = graph.edges[(0, 1)]
    assert edge.target.shape == (H // 8, W // 8, 2) and edge.weight.shape == (H // 8, W // 8)
    assert np.isnan(result.scale_shift).all()        # no mono prior configured


def test_black_frame_is_skipped_counted_and_tracking_goes_on():
    frames = _sequence(black=15)
    result = _track(frames, _settings())
    assert 15 not in result.keyframe_indices
    assert result.rejected >= 1
    assert np.all(np.isfinite(result.poses))
    clean = [f for f in frames if f.index != 15]
    keep = np.array([i for i in range(len(frames)) if i != 15])
    gt = np.stack([f.pose for f in clean])
    stats = ate((result.timestamps[keep], result.poses[keep]), (result.timestamps[keep], gt), align="sim3")
    assert stats["ate_rmse_m"] < 0.02, stats


def test_parallax_edges_join_older_keyframes_and_keep_the_trajectory(clean_run):
    frames, _ = clean_run
    result = _track(frames, _settings(parallax_edges=1, max_proximity_edges=0))   # no proximity edges
    long_edges = {(i, j) for (i, j) in result.graph.edges if abs(i - j) > 2}
    assert long_edges and all((j, i) in long_edges for i, j in long_edges)   # beyond the radius, both ways
    assert _ate(result, frames)["ate_rmse_m"] < 0.01


def test_edges_to_the_previous_keyframe_only_track(clean_run):
    """tracking.radius 1: a held keyframe whose only edges reach held keyframes is left out of the stage."""
    frames, _ = clean_run
    result = _track(frames, _settings(radius=1, max_proximity_edges=0))
    assert all(abs(i - j) == 1 for i, j in result.graph.edges)
    assert _ate(result, frames)["ate_rmse_m"] < 0.01


class _AffinePrior:
    """A mono prior that is GT up to an affine map in inverse depth (what DSPO's scale/shift absorbs)."""

    class _Output:
        def __init__(self, depth):
            self._depth = depth

        def depth(self):
            return self._depth

    def __call__(self, image, frame):
        return self._Output(1.0 / (0.5 / frame.depth + 0.1))


@pytest.mark.parametrize("mode", ["dspo", "joint"])
def test_mono_prior_modes_fit_scale_shift_and_track(mode):
    frames = _sequence(n=20)
    result = _track(frames, _settings(mode=mode), prior=_AffinePrior())
    assert np.all(np.isfinite(result.scale_shift)) and np.all(result.scale_shift[:, 0] > 0)
    # Tracker disparity = theta / mono + gamma with mono = 1 / (0.5 / z + 0.1): theta * (0.5 / z + 0.1) + gamma
    # must be proportional to 1/z, i.e. gamma = -0.1 theta, for every keyframe.
    theta, gamma = result.scale_shift[:, 0], result.scale_shift[:, 1]
    np.testing.assert_allclose(gamma, -0.1 * theta, rtol=0.2, atol=0.02 * theta.max())
    stats = _ate(result, frames)
    assert stats["ate_rmse_m"] < 0.01, stats


def test_settings_name_missing_and_bad_keys():
    section = load_config()["tracking"]
    del section["radius"]
    with pytest.raises(ConfigError, match="tracking.radius is missing"):
        TrackerSettings.from_config(section)
    with pytest.raises(ConfigError, match=r"tracking.mode='bogus': expected one of dba \| dspo \| joint"):
        _settings(mode="bogus")
    with pytest.raises(ConfigError, match=r"tracking.fixed_keyframes=2: must be < tracking.window \(2\)"):
        _settings(window=2)


def _two_keyframe_graph(weight):
    from fgslam.graph import Edge, KeyframeGraph
    from fgslam.graph.grid import grid_intrinsics, predict_targets
    graph = KeyframeGraph(grid_intrinsics(K, 8))
    disparity = np.full((H // 8, W // 8), 0.5)
    truth = _pose(3)
    for k, pose in enumerate((np.eye(4), truth)):
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((H, W, 3), np.float32), pose=pose,
                           disparity=disparity.copy())
    for i, j in ((0, 1), (1, 0)):
        target, _ = predict_targets(graph.keyframes[i].pose, graph.keyframes[j].pose, disparity, graph.intrinsics)
        graph.set_edge(Edge(i, j, target, np.full(disparity.shape, weight)))
    return graph, truth


def _window_optimizer():
    from fgslam.tracking.window import WindowOptimizer, WindowSettings
    return WindowOptimizer(WindowSettings(alpha1=0.01, alpha2=1.0, robust=0.5, min_valid_fraction=0.2,
                                          max_cost_ratio=10.0))


def test_window_recovers_a_perturbed_pose():
    graph, truth = _two_keyframe_graph(1.0)
    perturbed = truth.copy()
    perturbed[:3, :3] = perturbed[:3, :3] @ cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    graph.keyframes[1].pose = perturbed
    report = _window_optimizer().optimize(graph, [0, 1], {0}, "poses", iterations=20)
    assert report.accepted and report.cost_after < 1e-6 * report.cost_before
    # Depth and translation share the monocular scale; the rotation is fully determined.
    np.testing.assert_allclose(graph.keyframes[1].pose[:3, :3], truth[:3, :3], atol=1e-5)
    np.testing.assert_array_equal(graph.keyframes[0].pose, np.eye(4))


def test_window_rejects_an_update_without_constrained_pixels():
    graph, truth = _two_keyframe_graph(0.0)
    before = graph.keyframes[1].disparity.copy()
    report = _window_optimizer().optimize(graph, [0, 1], {0}, "poses", iterations=5)
    assert not report.accepted and "too few valid pixels" in report.reason
    np.testing.assert_array_equal(graph.keyframes[1].disparity, before)


def _zero_baseline_graph(scale: float):
    """Five keyframes on a curved path with keyframes 0 and 1 at the same position (a pure rotation
    between the held pair), exact flow; keyframes 2-4 start with translations (about keyframe 0) and
    depths both scaled by `scale`, which every edge among 2-4 accepts."""
    from factors.synthetic import make_window
    from fgslam.geometry import pose3_to_matrix
    from fgslam.graph import Edge, KeyframeGraph
    from fgslam.graph.grid import predict_targets
    window = make_window(5, out_edges=2, shape=(24, 32))
    poses = [pose3_to_matrix(p) for p in window.poses]
    poses[1][:3, 3] = poses[0][:3, 3]
    graph = KeyframeGraph(window.intrinsics)
    for k, (pose, disparity) in enumerate(zip(poses, window.disparities)):
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((24, 32, 3), np.float32), pose=pose.copy(),
                           disparity=disparity.copy())
    for i in range(5):
        for j in (i - 2, i - 1, i + 1, i + 2):
            if 0 <= j < 5:
                target, _ = predict_targets(poses[i], poses[j], window.disparities[i], window.intrinsics)
                graph.set_edge(Edge(i, j, target, np.ones(window.shape)))
    for k in (2, 3, 4):
        kf = graph.keyframes[k]
        kf.pose[:3, 3] = poses[0][:3, 3] + scale * (poses[k][:3, 3] - poses[0][:3, 3])
        kf.disparity = kf.disparity / scale
    return graph, poses, window.disparities


def _free_translation_error(graph, poses) -> tuple[float, float]:
    """The free keyframes' (2-4) largest position error, and the window's baseline it is judged against."""
    error = max(np.linalg.norm(graph.keyframes[k].pose[:3, 3] - poses[k][:3, 3]) for k in (2, 3, 4))
    return error, np.linalg.norm(poses[4][:3, 3] - poses[0][:3, 3])


@pytest.mark.parametrize("anchor", [0.0, 1.0])
def test_held_depths_pin_the_window_scale_when_the_held_poses_barely_move(anchor):
    """Two held poses with no baseline between them leave the scale free: a window started at the wrong
    scale stays there (its cost is already ~0) unless the held keyframes' depths are held too."""
    graph, poses, disparities = _zero_baseline_graph(1.3)
    report = _window_optimizer().optimize(graph, [0, 1, 2, 3, 4], {0, 1}, "poses", iterations=30,
                                          depth_anchor=anchor)
    assert report.accepted
    error, baseline = _free_translation_error(graph, poses)
    if anchor:
        assert error < 1e-4 * baseline
        for k in (0, 1):       # held keyframes keep their depths exactly
            np.testing.assert_array_equal(graph.keyframes[k].disparity, disparities[k])
    else:
        assert error > 0.2 * baseline


@pytest.mark.parametrize("damping", [0.0, 1.0])
def test_damped_depths_keep_the_translations_from_shrinking(damping):
    """With no baseline between the held poses the flow accepts translations and depths shrunk together:
    free keyframes started at half their translation stay collapsed unless their depths are damped."""
    graph, poses, disparities = _zero_baseline_graph(1.0)
    for k in (2, 3, 4):
        kf = graph.keyframes[k]
        kf.pose[:3, 3] = poses[0][:3, 3] + 0.5 * (poses[k][:3, 3] - poses[0][:3, 3])
    report = _window_optimizer().optimize(graph, [0, 1, 2, 3, 4], {0, 1}, "poses", iterations=30,
                                          depth_damping=damping)
    assert report.accepted
    error, baseline = _free_translation_error(graph, poses)
    if damping:
        assert error < 0.01 * baseline
    else:
        assert error > 0.2 * baseline

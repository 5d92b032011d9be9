"""Backend on a drifted keyframe graph of the synthetic loop scene.

The graph is what a drifting tracker leaves: keyframes on the synthetic loop path, rendered images and
true grid depths, but poses that accumulated a small rotation/translation bias per step, and temporal
flow edges that agree with the drifted poses (so without a loop nothing can undo the drift). Loop
edges are measured by DIS on the rendered images, i.e. they carry the true geometry.
"""
import cv2
import numpy as np
import pytest

from fgslam.backend import Backend, BackendSettings, BackendUpdate
from fgslam.backend.loops import loop_candidates
from fgslam.backend.problem import build_problem
from fgslam.backend.update import diff_update
from fgslam.config import ConfigError, load_config
from fgslam.data.synth import Renderer, build_scene, camera_path, default_intrinsics
from fgslam.eval.trajectory import ate
from fgslam.flow.dis import DISFlow
from fgslam.geometry import pixel_grid
from fgslam.graph import Edge, KeyframeGraph, measure_edge
from fgslam.graph.gauge import choose_gauge
from fgslam.graph.grid import grid_intrinsics, predict_targets

NUM_KF, SIZE, STRIDE = 32, (320, 240), 8


def _settings(**overrides) -> BackendSettings:
    section = dict(load_config()["backend"])
    section.update(overrides)
    return BackendSettings.from_config(section)


@pytest.fixture(scope="module")
def scene():
    """True poses, images and grid inverse depths of NUM_KF keyframes around the loop (the last few
    revisit the first)."""
    poses = camera_path(NUM_KF + 1, loop=True)[:NUM_KF]
    intrinsics = default_intrinsics(*SIZE)
    renderer = Renderer(build_scene(0), intrinsics, *SIZE)
    images, disparities = [], []
    h, w = SIZE[1] // STRIDE, SIZE[0] // STRIDE
    for T in poses:
        image, depth = renderer.render(T)
        images.append(image.astype(np.float32) / 255.0)
        disparities.append(cv2.resize(1.0 / np.maximum(depth, 0.1), (w, h), interpolation=cv2.INTER_AREA))
    return poses, images, disparities, grid_intrinsics(intrinsics, STRIDE)


def _drifted_graph(scene, seed=0) -> KeyframeGraph:
    poses, images, disparities, intrinsics = scene
    rng = np.random.default_rng(seed)
    bias = np.eye(4)
    bias[:3, :3] = cv2.Rodrigues(np.array([0.0, 0.003, 0.001]))[0]
    bias[:3, 3] = [0.004, 0.0, 0.002]
    drifted = [poses[0]]
    for k in range(1, len(poses)):
        drifted.append(drifted[-1] @ np.linalg.inv(poses[k - 1]) @ poses[k] @ bias)
    graph = KeyframeGraph(intrinsics)
    for k in range(len(poses)):
        graph.add_keyframe(frame=k, timestamp=float(k), image=images[k], pose=drifted[k].copy(),
                           disparity=disparities[k].copy())
    for k in range(len(poses)):
        for j in range(max(0, k - 2), min(len(poses), k + 3)):
            if j != k:
                target, valid = predict_targets(drifted[k], drifted[j], disparities[k], intrinsics)
                inside = valid & (target[..., 0] > 0) & (target[..., 0] < target.shape[1] - 1) \
                    & (target[..., 1] > 0) & (target[..., 1] < target.shape[0] - 1)
                target = target + 0.05 * rng.standard_normal(target.shape)
                graph.set_edge(Edge(k, j, target, inside.astype(np.float64)))
    return graph


def _ate(graph, scene) -> float:
    stamps = np.arange(len(graph.keyframes), dtype=np.float64)
    return ate((stamps, graph.poses), (stamps, np.asarray(scene[0])))["ate_rmse_m"]


def test_normalisation_keeps_the_cost_and_sets_median_inverse_depth_to_one(scene):
    graph = _drifted_graph(scene)
    graph.keyframes[2].disparity.flat[0] = 1e30     # a runaway pixel must not set the scale
    problem = build_problem(graph, choose_gauge(graph), robust=0.5)
    cost = sum(f.cost(problem.values) for f in problem.factors.values())
    expected = np.median([np.median(kf.disparity) for kf in graph.keyframes])
    assert expected == pytest.approx(np.median([np.median(d) for d in scene[2]]), rel=0.05)
    scale = graph.normalise_scale()
    assert scale == pytest.approx(expected)
    assert np.median([np.median(kf.disparity) for kf in graph.keyframes]) == pytest.approx(1.0)
    problem = build_problem(graph, choose_gauge(graph), robust=0.5)
    assert sum(f.cost(problem.values) for f in problem.factors.values()) == pytest.approx(cost, rel=1e-6)


def test_build_problem_reuses_the_factors_of_unchanged_keyframes(scene):
    """iSAM2's path: a keyframe whose out-edges are unchanged keeps its factor (and its solved depths);
    one whose edges changed gets a new factor; depths the tracker changed become the warm start."""
    graph = _drifted_graph(scene)
    gauge = choose_gauge(graph)
    first = build_problem(graph, gauge, robust=0.5)
    cost = sum(f.cost(first.values) for f in first.factors.values())
    graph.set_edge(Edge(3, 4, graph.edges[(3, 4)].target + 0.1, graph.edges[(3, 4)].weight))
    graph.keyframes[5].disparity = graph.keyframes[5].disparity * 1.01
    reuse = {k: (first.signatures[k], f) for k, f in first.factors.items()}
    second = build_problem(graph, gauge, robust=0.5, reuse=reuse)
    assert second.factors[3] is not first.factors[3]
    assert all(second.factors[k] is first.factors[k] for k in first.factors if k != 3)
    assert np.array_equal(second.factors[5].disparity, graph.keyframes[5].disparity)
    fresh = build_problem(graph, gauge, robust=0.5)
    reused_cost = sum(f.cost(second.values) for f in second.factors.values())
    assert reused_cost == pytest.approx(sum(f.cost(fresh.values) for f in fresh.factors.values()), rel=1e-9)
    assert reused_cost != pytest.approx(cost, rel=1e-9)


def test_loop_candidates_are_the_revisit_and_spread_by_nms(scene):
    graph = _drifted_graph(scene)
    recent = range(NUM_KF - 4, NUM_KF)
    dense = loop_candidates(graph, recent, min_gap=12, max_flow=12.0, nms=0, max_loops=4)
    assert len(dense) >= 3, "the revisit of the start must give loop candidates"
    assert all(i >= NUM_KF - 4 and j <= 3 for i, j in dense)
    flows = [max(graph.predicted_flow(i, j), graph.predicted_flow(j, i)) for i, j in dense]
    assert flows == sorted(flows) and flows[-1] < 12.0
    spread = loop_candidates(graph, recent, min_gap=12, max_flow=12.0, nms=2, max_loops=4)
    assert spread[0] == dense[0]
    assert all(abs(a[0] - b[0]) > 2 or abs(a[1] - b[1]) > 2 for a in spread for b in spread if a != b)
    assert loop_candidates(graph, range(12, 16), min_gap=12, max_flow=12.0, nms=2, max_loops=4) == []
    assert loop_candidates(graph, recent, min_gap=12, max_flow=12.0, nms=0, max_loops=4,
                           exclude={dense[0]})[0] == dense[1]


def test_loop_closure_cuts_the_drift(scene):
    graph = _drifted_graph(scene)
    drifted_ate = _ate(graph, scene)
    backend = Backend(graph, DISFlow(), _settings())
    update = backend.maybe_run(NUM_KF)
    assert update is not None and update.kind == "global_ba"
    assert update.loops and all(i >= NUM_KF - 4 and j <= 3 for i, j in update.loops)
    assert backend.counters.loops_accepted == len(update.loops) and backend.counters.ba_runs == 1
    closed_ate = _ate(graph, scene)
    assert closed_ate <= 0.7 * drifted_ate, (drifted_ate, closed_ate)
    # The update describes the graph's new state.
    kf = graph.keyframes[NUM_KF - 1]
    np.testing.assert_array_equal(update.poses[kf.id], kf.pose)


def test_a_loop_between_scheduled_runs_goes_through_isam2(scene):
    graph = _drifted_graph(scene)
    drifted_ate = _ate(graph, scene)
    backend = Backend(graph, DISFlow(), _settings(global_ba=False, incremental=True, window=0))
    assert backend.maybe_run(NUM_KF - 12) is None           # nothing to close yet, no BA scheduled
    update = backend.maybe_run(NUM_KF)
    assert update.kind == "loop" and update.loops
    assert backend.counters.isam_updates >= 1 and backend.counters.ba_runs == 0
    assert _ate(graph, scene) <= 0.7 * drifted_ate


def test_global_ba_without_loops_cannot_undo_the_drift(scene):
    graph = _drifted_graph(scene)
    drifted_ate = _ate(graph, scene)
    Backend(graph, DISFlow(), _settings(loop=False)).maybe_run(NUM_KF)
    assert _ate(graph, scene) > 0.8 * drifted_ate


def test_a_ba_that_buys_next_to_nothing_leaves_the_graph_as_it_was(scene):
    """Without a loop the drifted graph's edges already agree with its poses (to 0.05 grid px of noise): the
    BA can only fit that noise. Below `min_gain` it is not applied, and the graph is not rescaled either; with the
    gate off it moves every keyframe."""
    graph = _drifted_graph(scene)
    before = graph.snapshot()
    backend = Backend(graph, DISFlow(), _settings(loop=False))
    backend.maybe_run(NUM_KF)
    assert backend.counters.ba_runs == 1 and backend.counters.insignificant_updates == 1
    for kf, pose, disparity in zip(graph.keyframes, before.poses, before.disparities):
        np.testing.assert_array_equal(kf.pose, pose)
        np.testing.assert_array_equal(kf.disparity, disparity)
    ungated = _drifted_graph(scene)
    Backend(ungated, DISFlow(), _settings(loop=False, min_gain=0.0)).maybe_run(NUM_KF)
    turned = [np.abs(kf.pose[:3, :3] - pose[:3, :3]).max() for kf, pose in zip(ungated.keyframes[1:], before.poses[1:])]
    assert min(turned) > 0                  # rotations: not just the scale normalisation


def _force_loop(backend: Backend, i: int, j: int, edges=None) -> BackendUpdate:
    """The loop pair (i, j) through the backend's loop path whatever the geometry says: measured by its flow
    method (the appearance check applies) or given as its two `edges` (i->j, j->i), then optimised and
    residual-tested as a detected loop would be. The wrong-loop tests: those checks must keep a bad pair out."""
    before = backend.graph.snapshot()
    if edges is None:
        loops = backend._measure_pairs([(i, j)])
    else:
        for edge in edges:
            backend.graph.set_edge(edge)
        loops = [(i, j)]
    kept = backend._optimise(loops, backend._loop_solver(), backend.s.iterations, scheduled=False) if loops else []
    return diff_update("loop", before, backend.graph, kept)


def test_a_wrong_loop_is_rejected_and_the_estimate_restored(scene):
    graph = _drifted_graph(scene)
    before = graph.snapshot()
    backend = Backend(graph, DISFlow(), _settings(loop_min_confidence=0.0))
    # Keyframes 6 and 18 are on opposite sides of the room; claim they see the same thing (zero flow).
    identity = pixel_grid(*graph.keyframes[0].disparity.shape)
    ones = np.ones(identity.shape[:2])
    update = _force_loop(backend, 18, 6, edges=[Edge(18, 6, identity, ones), Edge(6, 18, identity, ones)])
    assert update.loops == [] and update.poses == {}
    assert backend.counters.loops_rejected == 1 and backend.counters.loops_accepted == 0
    assert (18, 6) not in graph.edges and (6, 18) not in graph.edges
    for kf, pose in zip(graph.keyframes, before.poses):
        np.testing.assert_array_equal(kf.pose, pose)


def test_loop_edges_are_measured_with_the_trackers_flow_border(scene):
    """DIS shortens flow near the image border, so the tracker gives those pixels no weight
    (tracking.flow_border); loop edges must be measured the same way, or that bias enters the BA
    through them (synth 120 frames: ATE 1.13 -> 1.05 cm, synth --loop 0.67 -> 0.56 cm)."""
    graph = _drifted_graph(scene)
    backend = Backend(graph, DISFlow(), _settings(), border=STRIDE)
    backend.maybe_run(NUM_KF)
    assert backend.loop_pairs
    ring = np.ones(graph.keyframes[0].disparity.shape, dtype=bool)
    ring[1:-1, 1:-1] = False             # grid cells whose image block lies within STRIDE px of the border
    for i, j in backend.loop_pairs:
        for edge in (graph.edges[(i, j)], graph.edges[(j, i)]):
            assert not edge.weight[ring].any() and edge.weight[~ring].mean() > 0.3
    plain = measure_edge(graph, DISFlow(), *backend.loop_pairs[0])
    assert plain.weight[ring].mean() > 0.3           # without the border those pixels count fully


def test_appearance_check_refuses_a_pair_of_different_places(scene):
    graph = _drifted_graph(scene)
    backend = Backend(graph, DISFlow(), _settings())
    update = _force_loop(backend, 18, 6)
    assert update.loops == [] and backend.counters.loops_rejected == 1


def test_diff_update_reports_the_keyframes_whose_geometry_changed(scene):
    graph = _drifted_graph(scene)
    before = graph.snapshot()
    graph.write(3, disparity=graph.keyframes[3].disparity / 2.0)     # depth doubles
    graph.write(5, pose=graph.keyframes[5].pose @ np.diag([1.0, 1.0, 1.0, 1.0]))
    graph.write(7, pose=graph.keyframes[7].pose + 1e-3)
    graph.restore(before)                                             # written twice, back where it was
    graph.write(3, disparity=graph.keyframes[3].disparity / 2.0)
    assert graph.changed(dict(enumerate(before.revisions))) == [3, 7]
    update = diff_update("loop", before, graph, [])
    assert isinstance(update, BackendUpdate) and sorted(update.poses) == [3]     # its depths changed


def test_settings_come_from_base_yaml_and_reject_bad_values():
    settings = _settings()
    assert settings.loop and settings.global_ba and settings.every >= 1
    with pytest.raises(ConfigError, match="backend.every=0: must be >= 1"):
        _settings(every=0)
    with pytest.raises(ConfigError, match="backend.window=1: must be 0"):
        _settings(window=1)
    with pytest.raises(ConfigError, match="backend.loop_min_gap is missing"):
        section = dict(load_config()["backend"])
        del section["loop_min_gap"]
        BackendSettings.from_config(section)


def test_the_final_ba_re_measures_the_loop_edges_from_the_corrected_geometry(scene):
    graph = _drifted_graph(scene)
    backend = Backend(graph, DISFlow(), _settings(final_loop_rounds=1))
    backend.maybe_run(NUM_KF)
    closed_ate = _ate(graph, scene)
    i, j = backend.loop_pairs[0]
    good = graph.edges[(i, j)]
    graph.set_edge(Edge(i, j, good.target + 2.0, good.weight))     # as if measured from far-off poses
    backend.finish()
    assert backend.counters.loop_rounds == 1
    observed = graph.edges[(i, j)].weight > 0
    assert np.median(np.abs(graph.edges[(i, j)].target - good.target)[observed]) < 0.5
    assert _ate(graph, scene) <= 1.1 * closed_ate


def test_a_streaming_ba_moves_only_its_window_and_still_closes_the_loop(scene):
    """With `window` below the graph's length, a loop is absorbed by LM over the newest keyframes: the
    older ones keep their poses and depths exactly, and the loop still corrects the drifted window."""
    graph = _drifted_graph(scene)
    window = NUM_KF // 2
    before = [(kf.pose.copy(), kf.disparity.copy()) for kf in graph.keyframes]
    tail_error = _tail_error(graph, scene, window)
    backend = Backend(graph, DISFlow(), _settings(global_ba=False, window=window, loop_window=window))
    update = backend.maybe_run(NUM_KF)
    assert update.kind == "loop" and update.loops
    assert backend.counters.ba_runs >= 1 and backend.counters.isam_updates == 0
    for kf, (pose, disparity) in zip(graph.keyframes[: NUM_KF - window], before):
        np.testing.assert_array_equal(kf.pose, pose)
        np.testing.assert_array_equal(kf.disparity, disparity)
    assert set(update.poses) <= set(range(NUM_KF - window, NUM_KF))
    assert _tail_error(graph, scene, window) <= 0.7 * tail_error


def _tail_error(graph, scene, window: int) -> float:
    """RMS position error of the newest `window` keyframes in the frame of the oldest ones (which a
    local BA holds): the true poses mapped by the Sim(3) that aligns the held part."""
    from evo.core.geometry import umeyama_alignment
    est = graph.poses[:, :3, 3]
    true = np.asarray(scene[0])[: len(est), :3, 3]
    head = slice(0, len(est) - window)
    rotation, translation, scale = umeyama_alignment(true[head].T, est[head].T, True)
    mapped = scale * true @ rotation.T + translation
    return float(np.sqrt(np.mean(np.sum((est[-window:] - mapped[-window:]) ** 2, axis=1))))

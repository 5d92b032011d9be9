"""Graph plug-ins: their factors and depth terms are in the frontend window, the global BA and the iSAM2
problems; the gauge defers to a plug-in that fixes scale or position; the built-ins' factors, inputs and
errors; the example's factor."""
from __future__ import annotations

import importlib.util

import gtsam
import numpy as np
import pytest
from conftest import REPO
from test_factors import relative_error, tangent_fd

from factors import DepthTerms
from factors.synthetic import make_window
from fgslam.backend.incremental import IncrementalSolver
from fgslam.backend.problem import build_problem
from fgslam.config import ConfigError, load_config
from fgslam.data import dataset_from_config
from fgslam.data.errors import DatasetError
from fgslam.data.synth import generate
from fgslam.geometry import Sim3
from fgslam.graph import Edge, KeyframeGraph, pose_key
from fgslam.graph.gauge import choose_gauge
from fgslam.plugins import GraphPlugin, PluginError, PluginSet, RunView, load_plugins
from fgslam.settings.sections import check_config
from fgslam.tracking.window import WindowOptimizer, WindowSettings

SHAPE, STRIDE, NUM_KF = (6, 8), 8, 6


class Marker(GraphPlugin):
    """A GPS-like factor on every pose it is offered and a depth term on every keyframe: easy to find."""

    def __init__(self, fixes=frozenset(), world=None):
        self.offered, self.terms, self._fixes, self._world = [], {}, frozenset(fixes), world

    def pose_factors(self, run, keyframes):
        self.offered.append(list(keyframes))
        noise = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
        return [gtsam.GPSFactor(run.keyframe(i).pose_key, run.keyframe(i).pose[:3, 3], noise) for i in keyframes]

    def depth_terms(self, run, keyframe):
        if keyframe not in self.terms:
            kf = run.keyframe(keyframe)
            self.terms[keyframe] = DepthTerms(kf.disparity, np.full(kf.disparity.shape, 0.5))
        return self.terms[keyframe]

    def fixes(self):
        return self._fixes

    def world(self, run):
        return self._world


class Dataset:
    """What a RunView needs of a dataset."""

    def __init__(self, count):
        self.timestamps = np.arange(count, dtype=float)
        self.camera = None


def keyframe_graph() -> KeyframeGraph:
    window = make_window(NUM_KF, 2, SHAPE, noise_px=0.2, seed=5)
    graph = KeyframeGraph(window.intrinsics)
    for k in range(NUM_KF):
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((1, 1, 3), np.float32),
                           pose=window.poses[k].matrix(), disparity=window.disparities[k] * 1.05)
    for i, edges in window.edges.items():
        for e in edges:
            graph.set_edge(Edge(i, e.j_key, e.target, e.weight))
    return graph


def plugin_set(plugin: GraphPlugin) -> PluginSet:
    return PluginSet([("marker", plugin)], RunView({}, Dataset(NUM_KF), STRIDE))


def gps_keys(nonlinear: gtsam.NonlinearFactorGraph) -> list[int]:
    return sorted(nonlinear.at(k).keys()[0] for k in range(nonlinear.size())
                  if isinstance(nonlinear.at(k), gtsam.GPSFactor))


def poses(*ids):
    return [pose_key(i) for i in ids]


# ------------------------------------------------------------------------ the three solvers' problems

def test_plugin_terms_are_in_the_frontend_window():
    graph, marker = keyframe_graph(), Marker()
    optimizer = WindowOptimizer(WindowSettings(0.01, 1.0, 0.5, 0.2, 10.0), plugin_set(marker))
    problem = optimizer.problem(graph, list(range(NUM_KF)), {0, 1}, "poses")
    assert gps_keys(problem.graph) == poses(2, 3, 4, 5)         # the free poses only: the held are no variables
    assert all(f.depth_terms is marker.terms[i] for i, f in problem.factors.items())
    assert optimizer.optimize(graph, list(range(NUM_KF)), {0, 1}, "poses", 3).accepted


def test_plugin_terms_are_in_the_global_and_local_ba():
    graph, marker = keyframe_graph(), Marker()
    problem = build_problem(graph, choose_gauge(graph), 0.5, plugins=plugin_set(marker))
    assert gps_keys(problem.graph()) == poses(*range(NUM_KF))
    assert all(f.depth_terms is marker.terms[i] for i, f in problem.factors.items())
    local = build_problem(graph, None, 0.5, active={4, 5}, plugins=plugin_set(marker))
    assert gps_keys(local.graph()) == sorted(local.values.keys())    # the active and the held keyframes


def test_plugin_terms_are_in_the_isam2_problem_once():
    graph, marker = keyframe_graph(), Marker()
    solver = IncrementalSolver()
    for _ in range(2):               # an update replaces the plug-ins' factors instead of adding them again
        problem = build_problem(graph, choose_gauge(graph), 0.5, reuse=solver.active(), plugins=plugin_set(marker))
        solver.update(problem, 0)
        held = solver._isam.getFactorsUnsafe()
        present = gtsam.NonlinearFactorGraph()
        for k in range(held.size()):
            if held.exists(k):
                present.push_back(held.at(k))
        assert gps_keys(present) == poses(*range(NUM_KF))
    assert all(f.depth_terms is marker.terms[i] for i, f in solver.factors.items())


def test_depth_terms_change_a_factor_signature():
    graph = keyframe_graph()
    plain = build_problem(graph, choose_gauge(graph), 0.5)
    marked = build_problem(graph, choose_gauge(graph), 0.5, plugins=plugin_set(Marker()))
    assert all(plain.signatures[i] != marked.signatures[i] for i in plain.signatures)


# ------------------------------------------------------------------------------------------ the gauge

def factor_types(nonlinear):
    return [type(nonlinear.at(k)).__name__ for k in range(nonlinear.size())]


@pytest.mark.parametrize("fixes, range_factor, translation_sigma", [
    ((), True, 1e-4), ({"scale"}, False, 1e-4), ({"scale", "position"}, False, 1e4)])
def test_the_global_gauge_drops_what_a_plugin_holds(fixes, range_factor, translation_sigma):
    graph = keyframe_graph()
    problem = build_problem(graph, choose_gauge(graph), 0.5, plugins=plugin_set(Marker(fixes)))
    types = factor_types(problem.gauge_graph)
    assert ("RangeFactorPose3" in types) == range_factor
    prior = problem.gauge_graph.at(types.index("PriorFactorPose3"))
    np.testing.assert_allclose(prior.noiseModel().sigmas(), [1e-4] * 3 + [translation_sigma] * 3)


def test_fix_gauge_maps_the_world_into_a_plugins_frame_instead_of_normalising():
    graph, before = keyframe_graph(), keyframe_graph()
    similarity = Sim3(gtsam.Rot3.Rz(0.3).matrix(), np.array([1.0, 2.0, 3.0]), 2.5)
    plugin_set(Marker(world=similarity)).fix_gauge(graph)
    for kf, old in zip(graph.keyframes, before.keyframes):
        np.testing.assert_allclose(kf.pose, similarity.apply_poses(old.pose), atol=1e-12)
        np.testing.assert_allclose(kf.disparity, old.disparity / 2.5)
    plugin_set(Marker()).fix_gauge(before)                 # nobody can tell: median inverse depth 1
    assert np.median([np.median(kf.disparity) for kf in before.keyframes]) == pytest.approx(1.0)


# -------------------------------------------------------------------------------- answers and errors

class Answers(GraphPlugin):
    def __init__(self, factors=(), terms=None, world=None):
        self.factors, self.terms, self._world = factors, terms, world

    def pose_factors(self, run, keyframes):
        return self.factors

    def depth_terms(self, run, keyframe):
        return self.terms

    def world(self, run):
        if isinstance(self._world, Exception):
            raise self._world
        return self._world


@pytest.mark.parametrize("plugin, call, message", [
    (Answers(factors=[3]), "pose_factors", "returned a int, not a gtsam factor"),
    (Answers(factors=5), "pose_factors", "returned int, not a list"),
    (Answers(factors=[gtsam.GPSFactor(pose_key(0), np.zeros(3), gtsam.noiseModel.Unit.Create(3))]), "pose_factors",
     "x0, which are not poses of the problem's keyframes"),
    (Answers(terms=np.ones(SHAPE)), "depth_terms", "returned ndarray, not factors.DepthTerms"),
    (Answers(terms=DepthTerms(np.ones((2, 2)), np.ones((2, 2)))), "depth_terms", "terms on a (2, 2) grid"),
    (Answers(world=np.eye(4)), "fix_gauge", "world() returned"),
    (Answers(world=KeyError("gps")), "fix_gauge", "failed in world: KeyError: 'gps'"),
])
def test_a_plugin_answer_the_solvers_cannot_use_names_the_plugin(plugin, call, message):
    graph, plugins = keyframe_graph(), plugin_set(plugin)
    with pytest.raises(PluginError, match="graph plug-in 'marker'") as error:
        {"pose_factors": lambda: plugins.pose_factors(graph, [1, 2]),
         "depth_terms": lambda: plugins.depth_terms(graph, 1),
         "fix_gauge": lambda: plugins.fix_gauge(graph)}[call]()
    assert message in str(error.value)


def test_a_plugin_from_outside_receives_its_own_settings_from_its_section():
    from plugin_fixtures import OdometrySettings, odometry

    listed = "graph.plugins=[plugin_fixtures:odometry]"
    cfg = load_config(None, [listed, "graph.odometry.sigma=0.3", "graph.odometry.log=wheel.csv"])
    plugin = load_plugins(cfg["graph"]["plugins"], RunView(cfg, Dataset(3), STRIDE)).plugins[0][1]
    assert plugin.settings == OdometrySettings(sigma=0.3, mode="3d", log="wheel.csv")
    plugin = load_plugins(["plugin_fixtures:odometry"], RunView(load_config(), Dataset(3), STRIDE)).plugins[0][1]
    assert plugin.settings == OdometrySettings()                  # no section: the plug-in's own defaults
    with pytest.raises(ConfigError, match="graph.odometry.sigma=-1.0: must be > 0.0"):
        load_plugins([odometry], RunView({"graph": {"odometry": {"sigma": -1.0}}}, Dataset(3), STRIDE))
    cfg["graph"]["plugins"] = []                                  # a factory given in Python reads the same section
    check_config(cfg, plugins=[odometry])
    with pytest.raises(ConfigError, match="graph.odometry: no plug-in in graph.plugins reads these settings"):
        check_config(cfg)
    with pytest.raises(ConfigError, match="'plugin_fixtures:sparse_depth' would read its settings from "
                                          "graph.sparse_depth"):
        load_config(None, ["graph.plugins=[plugin_fixtures:sparse_depth]"])


def test_loading_names_the_plugin_that_fails():
    run = RunView({}, Dataset(3), STRIDE)
    with pytest.raises(ValueError, match="plug-in 'no_such_module:factory' cannot be imported"):
        load_plugins(["no_such_module:factory"], run)
    with pytest.raises(ValueError, match="'gps' is neither a built-in plug-in"):
        load_plugins(["gps"], run)
    with pytest.raises(PluginError, match="'plugin_fixtures:not_a_plugin': its factory returned str"):
        load_plugins(["plugin_fixtures:not_a_plugin"], run)
    assert load_plugins(["plugin_fixtures:raising", lambda run: Marker()], run).labels[0] == "plugin_fixtures:raising"


# ------------------------------------------------------------------------------------------- sparse_depth

@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("plugins") / "scene", frames=8, size=(160, 120), seed=3)


def scene_view(scene, *overrides):
    cfg = load_config("synthetic", [f"data.path={scene}", *overrides])
    dataset = dataset_from_config(cfg)
    return RunView(cfg, dataset, STRIDE), dataset


def built_in(name: str, run: RunView) -> GraphPlugin:
    """The built-in plug-in `name` as a run loads it, with its settings from the run's config."""
    return load_plugins([name], run).plugins[0][1]


def test_sparse_depth_samples_metric_inverse_depths_and_scales_the_world_to_them(scene):
    run, dataset = scene_view(scene, "graph.sparse_depth.samples=10")
    plugin = built_in("sparse_depth", run)
    graph = KeyframeGraph((1.0, 1.0, 0.0, 0.0))
    for frame in (0, 4):
        depth = dataset[frame].depth.astype(np.float64)
        grid = np.median(depth.reshape(15, STRIDE, 20, STRIDE).transpose(0, 2, 1, 3).reshape(15, 20, -1), axis=2)
        graph.add_keyframe(frame=frame, timestamp=float(dataset.timestamps[frame]), image=None, pose=np.eye(4),
                           disparity=3.0 / grid)                          # three times the metric inverse depth
    for kf in range(2):
        terms = plugin.depth_terms(run.at(graph), kf)
        used = terms.weight > 0
        assert terms.count == 10 and terms.shape == (15, 20)
        np.testing.assert_allclose(terms.inverse_depth[used], graph.keyframes[kf].disparity[used] / 3.0)
        np.testing.assert_allclose(terms.weight[used], 1.0 / (0.02 * terms.inverse_depth[used]))
    assert plugin.world(run.at(graph)).scale == pytest.approx(3.0)
    assert plugin.fixes() == {"scale"}


def test_sparse_depth_reads_a_folder_of_depth_images_like_the_dataset_depth(scene, tmp_path):
    run, dataset = scene_view(scene)
    for frame in (0, 5):
        np.save(tmp_path / f"depth_{frame:05d}.npy", dataset[frame].depth)
    from_folder = built_in("sparse_depth", scene_view(scene, f"graph.sparse_depth.folder={tmp_path}")[0])
    graph = KeyframeGraph((1.0, 1.0, 0.0, 0.0))
    graph.add_keyframe(frame=5, timestamp=0.0, image=None, pose=np.eye(4), disparity=np.ones((15, 20)))
    expected = built_in("sparse_depth", run).depth_terms(run.at(graph), 0)
    found = from_folder.depth_terms(run.at(graph), 0)
    np.testing.assert_allclose(found.inverse_depth, expected.inverse_depth, rtol=1e-6)
    np.testing.assert_array_equal(found.weight > 0, expected.weight > 0)


def test_sparse_depth_needs_depth():
    dataset = Dataset(3)
    dataset.name, dataset.has_gt_depth = "video", False
    with pytest.raises(ValueError, match="dataset video has no depth: set graph.sparse_depth.folder"):
        built_in("sparse_depth", RunView(load_config(), dataset, STRIDE))


# ------------------------------------------------------------------------------------------ position_prior

def write(path, lines):
    path.write_text("".join(f"{line}\n" for line in lines))
    return path


def test_position_prior_interpolates_fixes_and_aligns_the_world(scene, tmp_path):
    fixes = write(tmp_path / "fixes.txt", ["0.0 0 0 0 0 0 0 1", "1.0 2 0 0 0 0 0 1", "2.0 2 2 0 0 0 0 1",
                                           "5.0 0 0 0 0 0 0 1"])
    run, _ = scene_view(scene, f"graph.position_prior.file={fixes}", "graph.position_prior.sigma=0.1",
                        "graph.position_prior.max_gap=2.0", "graph.position_prior.min_spread=1.0")
    plugin = built_in("position_prior", run)
    position, sigma = plugin.fix_at(0.25)
    np.testing.assert_allclose(position, [0.5, 0, 0])
    assert sigma == pytest.approx(0.1 * np.hypot(0.75, 0.25))
    assert plugin.fix_at(1.0)[1] == 0.1 and plugin.fix_at(3.0) is None and plugin.fix_at(-1) is None   # gap 3 s > 2
    graph = KeyframeGraph((1.0, 1.0, 0.0, 0.0))
    truth = Sim3(gtsam.Rot3.Rz(0.4).matrix(), np.array([0.3, -0.2, 0.1]), 2.0)
    for t in (0.0, 1.0, 1.5):
        target = plugin.fix_at(t)[0]
        pose = np.eye(4)
        pose[:3, 3] = truth.inverse().apply_points(target)
        graph.add_keyframe(frame=0, timestamp=t, image=None, pose=pose, disparity=np.ones((2, 2)))
    assert plugin.pose_factors(run.at(graph), [0, 1, 2]) == [] and plugin.fixes() == frozenset()
    found = plugin.world(run.at(graph))
    assert plugin.fixes() == {"scale", "position"}
    factors = plugin.pose_factors(run.at(graph), [0, 2])
    assert [f.keys()[0] for f in factors] == poses(0, 2) and all(isinstance(f, gtsam.GPSFactor) for f in factors)
    np.testing.assert_allclose(found.matrix, truth.matrix, atol=1e-9)


@pytest.mark.parametrize("lines, message", [
    (["0.0 0 0 0 0 0 0 1", "0.5 1 0 zero 0 0 0 1"], "fixes.txt:2: expected 8 numbers"),
    (["0.0 0 0 0 0 0 0 1", "0.0 1 0 0 0 0 0 1"], "fixes.txt:2: timestamp"),
    (["100.0 0 0 0 0 0 0 1", "101.0 1 0 0 0 0 0 1"], "fixes.txt: no fix within the run's time span"),
])
def test_a_bad_fix_file_names_the_file_and_line(scene, tmp_path, lines, message):
    fixes = write(tmp_path / "fixes.txt", lines)
    run, _ = scene_view(scene, f"graph.position_prior.file={fixes}")
    with pytest.raises(DatasetError, match="graph plug-in 'position_prior'") as error:
        load_plugins(["position_prior"], run)
    assert message in str(error.value)


@pytest.mark.slow
def test_position_fixes_make_the_trajectory_better_than_without_and_than_the_fixes(tmp_path):
    from bench.position_prior import main
    rows = main(["--out", str(tmp_path), "--frames", "120"])     # 5 cm fixes at 1 Hz
    assert rows["with position_prior"] < min(rows["without"], rows["fixes (none)"], rows["fixes (se3)"])


def test_the_position_factor_jacobian_matches_finite_differences():
    values = gtsam.Values()
    values.insert(pose_key(1), gtsam.Pose3(gtsam.Rot3.Rodrigues(0.2, -0.4, 0.3), np.array([0.5, 1.0, -2.0])))
    factor = gtsam.GPSFactor(pose_key(1), np.array([0.4, 1.2, -1.8]), gtsam.noiseModel.Isotropic.Sigma(3, 0.05))
    jacobian, _ = factor.linearize(values).jacobian()
    numeric = tangent_fd(factor.whitenedError, values, pose_key(1), 6)
    assert relative_error(jacobian, numeric) < 1e-6


# ------------------------------------------------------------------------------------------- the example

def example():
    spec = importlib.util.spec_from_file_location("custom_factor", REPO / "examples" / "custom_factor.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_example_height_factor_jacobian_matches_finite_differences():
    normal = np.array([0.1, -0.9, 0.3]) / np.linalg.norm([0.1, -0.9, 0.3])
    factor = example().height_factor(7, normal, 0.01)
    values = gtsam.Values()
    values.insert(7, gtsam.Pose3(gtsam.Rot3.Rodrigues(0.3, 0.2, -0.5), np.array([0.2, -0.3, 0.8])))
    jacobian, b = factor.linearize(values).jacobian()
    assert -b[0] == pytest.approx(normal @ np.array([0.2, -0.3, 0.8]) / 0.01)
    assert relative_error(jacobian, tangent_fd(factor.whitenedError, values, 7, 6)) < 1e-6


@pytest.mark.slow
def test_the_example_keeps_the_camera_at_its_height(capsys):
    """The factor acts: 0.040 -> 0.018 cm RMS of keyframe height change (2026-12-22, commit 1fd5d4f; at e90ee4f 0.03
    -> 0.02 cm, which this bound failed). The corridor drifts under a millimetre in height, so the factor holds
    little and ATE is no better with it (1.38 cm without, 1.97 cm with)."""
    found = example().main([])          # 60 frames at 320x240: shorter or smaller corridors show no drift to hold
    assert found["with"][0] < 0.5 * found["without"][0]
    assert "keyframe height change" in capsys.readouterr().out

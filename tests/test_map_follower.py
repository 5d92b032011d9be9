"""The map follows exactly the keyframes the graph says changed: the graph counts each change of a keyframe's
geometry in its revision, and the `MapFollower` deforms the mapped keyframes whose revision moved, none else."""
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from factors.synthetic import make_window
from fgslam.config import load_config
from fgslam.geometry import pose3_to_matrix
from fgslam.graph import Edge, GraphState, KeyframeGraph
from fgslam.graph.grid import predict_targets
from fgslam.runtime.profiling import StageTimes
from fgslam.session.map_follower import MapFollower, MappedKeyframe
from fgslam.tracking.window import WindowOptimizer, WindowSettings


class RecordingMapper:
    """What the follower asks of a `Mapper`: each deformation and re-fit, recorded."""

    def __init__(self):
        self.updates, self.refits = [], []

    def update_keyframes(self, poses, ratios):
        self.updates.append(({k: T.copy() for k, T in poses.items()}, dict(ratios)))

    def refit(self, keyframes, steps, check):
        self.refits.append(list(keyframes))


def _graph(n: int = 6) -> KeyframeGraph:
    """`n` keyframes of a synthetic window with exact flow edges to their two nearest neighbours."""
    window = make_window(n, out_edges=2, shape=(24, 32))
    graph = KeyframeGraph(window.intrinsics)
    poses = [pose3_to_matrix(p) for p in window.poses]
    for k, (pose, disparity) in enumerate(zip(poses, window.disparities)):
        graph.add_keyframe(frame=k, timestamp=float(k), image=None, pose=pose.copy(), disparity=disparity.copy())
    for i in range(n):
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                target, _ = predict_targets(poses[i], poses[j], window.disparities[i], window.intrinsics)
                graph.set_edge(Edge(i, j, target, np.ones(window.shape)))
    return graph


def _follower(graph: KeyframeGraph) -> tuple[MapFollower, RecordingMapper]:
    """A follower of `graph` whose map holds every keyframe as the graph has it now."""
    mapper, lock = RecordingMapper(), threading.RLock()
    dataset = SimpleNamespace(camera=SimpleNamespace(intrinsics=graph.intrinsics))
    follower = MapFollower(mapper, graph, load_config(overrides=["pipeline.mode=sequential"]), dataset, None, lock,
                           StageTimes(lock))
    for kf in graph.keyframes:
        follower.mapped[kf.id] = MappedKeyframe(kf.pose.copy(), float(np.median(kf.disparity)), kf.revision)
    return follower, mapper


def _polled(before, graph: KeyframeGraph) -> tuple[set[int], set[int]]:
    """The keyframes whose pose, and whose median depth, differ from `before` beyond the deformation's
    tolerances, found by comparing every keyframe."""
    poses = {k for k, kf in enumerate(graph.keyframes) if not np.allclose(kf.pose, before.poses[k], atol=1e-7)}
    depths = {k for k, kf in enumerate(graph.keyframes)
              if abs(np.median(before.disparities[k]) / np.median(kf.disparity) - 1.0) > 1e-6}
    return poses, depths


def test_the_follower_deforms_exactly_the_keyframes_an_update_changed():
    graph = _graph()
    follower, mapper = _follower(graph)
    assert follower.follow() == [] and mapper.updates == []          # nothing changed: nothing to deform
    before = graph.snapshot()
    moved = [kf.pose.copy() for kf in graph.keyframes]
    moved[1][:3, 3] += [0.05, 0.0, 0.0]
    moved[4][:3, 3] += [0.0, 0.02, 0.0]
    graph.restore(GraphState(moved, before.disparities, before.scale_shifts, before.revisions))  # writes all six
    graph.write(2, pose=graph.keyframes[2].pose.copy())              # the same values: not a change
    graph.write(5, disparity=graph.keyframes[5].disparity / 1.5)      # depths 1.5 times as far
    assert graph.changed(dict(enumerate(before.revisions))) == [1, 4, 5]
    follower.follow()
    (poses, ratios), = mapper.updates
    assert sorted(poses) == [1, 4] and sorted(ratios) == [5]
    np.testing.assert_array_equal(poses[4], graph.keyframes[4].pose)
    assert ratios[5] == pytest.approx(1.5)
    assert mapper.refits == [[1, 4, 5]]        # each moved by far more than backend.refit_shift of its depth
    assert follower.follow() == [] and len(mapper.updates) == 1       # seen: nothing new


def test_a_window_update_is_followed_as_polling_every_keyframe_would():
    """A real solver write-back (the frontend window over keyframes 3-5, 3 held): the keyframes the follower
    deforms are those that comparing every keyframe's arrays finds, and the ones outside the window stay."""
    graph = _graph()
    perturbed = graph.keyframes[4].pose.copy()
    perturbed[:3, 3] += [0.01, -0.01, 0.0]
    graph.write(4, pose=perturbed)
    follower, mapper = _follower(graph)
    before = graph.snapshot()
    optimizer = WindowOptimizer(WindowSettings(alpha1=0.01, alpha2=1.0, robust=0.5, min_valid_fraction=0.2,
                                               max_cost_ratio=10.0))
    assert optimizer.optimize(graph, [3, 4, 5], {3}, "poses", iterations=10).accepted
    assert set(graph.changed(dict(enumerate(before.revisions)))) <= {3, 4, 5}
    follower.follow()
    (poses, ratios), = mapper.updates
    polled_poses, polled_depths = _polled(before, graph)
    assert set(poses) == polled_poses and set(ratios) == polled_depths and 4 in poses

"""After an update that bends the trajectory, deformation alone leaves views misaligned; the MapFollower
spots the bent keyframes (a global rescale is not bending) and `Mapper.refit` re-aligns their views."""
import threading
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from fgslam.config import load_config
from fgslam.data.synth import Renderer, build_scene, camera_path, default_intrinsics
from fgslam.graph import KeyframeGraph
from fgslam.session.map_follower import MapFollower, MappedKeyframe
from mapping.losses import psnr
from mapping.mapper import Mapper

SIZE = (64, 48)


def _rotation_z(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


@pytest.fixture(scope="module")
def views():
    poses = camera_path(30)[::6][:3]
    intrinsics = default_intrinsics(*SIZE)
    renderer = Renderer(build_scene(0), intrinsics, *SIZE)
    return [(T, *renderer.render(T)) for T in poses], intrinsics


def _psnr(mapper, kf_id):
    kf = mapper.keyframes[kf_id]
    return psnr(mapper.render(kf.T_wc, kf.intrinsics, *SIZE, kf_id=kf_id).color, kf.image)


def test_refit_realigns_a_view_that_deformation_bent(views):
    frames, intrinsics = views
    # full-resolution steps: the default half-resolution views of these 64x48 frames (32x24) blur the
    # 3-degree turn this test measures
    mapper = Mapper({**load_config()["mapping"], "downsample": 1}, seed=0)
    for k, (T, image, depth) in enumerate(frames):
        mapper.add_keyframe(k, torch.from_numpy(image.astype(np.float32) / 255).permute(2, 0, 1),
                            torch.from_numpy(depth), T, intrinsics)
        mapper.optimize(30)
    before = _psnr(mapper, 2)
    # The update turns keyframe 2 (as a loop closure bends a trajectory) while its image stays: its own
    # Gaussians follow it, those of keyframes 0 and 1 that it sees do not.
    mapper.update_keyframes({2: frames[2][0] @ _rotation_z(3.0)})
    bent = _psnr(mapper, 2)
    mapper.refit([2], 40)
    refit = _psnr(mapper, 2)
    assert bent < before - 1.0, (before, bent)
    assert refit > bent + 1.0, (bent, refit)
    with pytest.raises(KeyError, match="unknown keyframe"):
        mapper.refit([7], 1)


def _changes(old_poses, new_poses, old_disparity, new_disparity):
    """`MapFollower.changes` after the graph's keyframes went from the old poses and depths to the new ones."""
    graph = KeyframeGraph((8.0, 8.0, 3.5, 2.5))
    for k, (T, d) in enumerate(zip(old_poses, old_disparity)):
        graph.add_keyframe(None, frame=k, timestamp=float(k), pose=T.copy(), disparity=d.copy())
    dataset = SimpleNamespace(camera=SimpleNamespace(intrinsics=graph.intrinsics))
    follower = MapFollower(None, graph, load_config(overrides=["pipeline.mode=sequential"]), dataset, None,
                           threading.RLock(), None)
    follower.mapped = {kf.id: MappedKeyframe(kf.pose.copy(), float(np.median(kf.disparity)), kf.revision)
                       for kf in graph.keyframes}
    for k, (T, d) in enumerate(zip(new_poses, new_disparity)):
        graph.write(k, pose=T, disparity=d)
    poses, ratios, bent = follower.changes()
    return bent, poses, ratios


def test_a_global_rescale_bends_nothing_a_turn_does():
    old = [np.eye(4) for _ in range(3)]
    for k, T in enumerate(old):
        T[:3, 3] = [0.3 * k, 0.1, 1.0]
    disparity = [np.full((6, 8), 0.5) for _ in old]
    rescaled = [T.copy() for T in old]
    for T in rescaled:
        T[:3, 3] *= 0.4                                  # normalise_scale: translations x s, depths x s
    bent, poses, ratios = _changes(old, rescaled, disparity, [d / 0.4 for d in disparity])
    assert bent == [] and sorted(poses) == [0, 1, 2] and ratios[1] == pytest.approx(0.4)
    turned = [T.copy() for T in rescaled]
    turned[2] = turned[2] @ _rotation_z(1.0)
    shifted = [T.copy() for T in rescaled]
    shifted[1][:3, 3] += [0.02, 0.0, 0.0]                # 1% of its 2 m median depth
    assert _changes(old, turned, disparity, [d / 0.4 for d in disparity])[0] == [2]
    assert _changes(old, shifted, disparity, [d / 0.4 for d in disparity])[0] == [1]
    deeper = [d / 0.4 for d in disparity]
    deeper[0] = deeper[0] / 1.02                        # keyframe 0's depth alone grows by 2%
    assert _changes(old, rescaled, disparity, deeper)[0] == [0]

"""The Gaussian map stays aligned through a loop-closing global BA (slow: maps 32 keyframes on CPU).

A map is built on the drifted keyframe graph of test_backend (at 160x120), the backend closes the loop,
the mapper deforms the Gaussians with the update (`Mapper.update_keyframes`), and the keyframes are
rendered again from their new poses: the mean keyframe PSNR must not drop by more than 0.5 dB.
"""
import cv2
import numpy as np
import pytest
import torch
from test_backend import NUM_KF, _drifted_graph, _settings, scene  # noqa: F401  (scene is a fixture)

from fgslam.backend import Backend
from fgslam.config import load_config
from fgslam.flow.dis import DISFlow
from fgslam.synth import default_intrinsics
from mapping.losses import psnr
from mapping.mapper import Mapper

MAP_SIZE = (160, 120)


def _keyframe_psnr(mapper, graph, intrinsics) -> float:
    values = []
    for kf in graph.keyframes:
        target = torch.from_numpy(cv2.resize(kf.image, MAP_SIZE, interpolation=cv2.INTER_AREA)).permute(2, 0, 1)
        out = mapper.render(kf.pose, intrinsics, *MAP_SIZE, kf_id=kf.id)
        values.append(psnr(out.color, target))
    return float(np.mean(values))


@pytest.mark.slow
def test_keyframe_psnr_survives_a_loop_closing_global_ba(scene):  # noqa: F811
    graph = _drifted_graph(scene)
    intrinsics = default_intrinsics(*MAP_SIZE)
    mapper = Mapper(load_config()["mapping"], seed=0)
    for kf in graph.keyframes:
        image = cv2.resize(kf.image, MAP_SIZE, interpolation=cv2.INTER_AREA)
        depth = cv2.resize((1.0 / kf.disparity).astype(np.float32), MAP_SIZE, interpolation=cv2.INTER_LINEAR)
        mapper.add_keyframe(kf.id, torch.from_numpy(image).permute(2, 0, 1), depth, kf.pose, intrinsics)
        mapper.optimize(20)
    mapper.finalize(100)
    before = _keyframe_psnr(mapper, graph, intrinsics)
    update = Backend(graph, DISFlow(), _settings()).maybe_run(NUM_KF)
    assert update.loops, "the loop must close for this check to mean anything"
    moved = mapper.update_keyframes(update.poses, update.depth_ratios)
    after = _keyframe_psnr(mapper, graph, intrinsics)
    print(f"keyframe PSNR before {before:.2f} dB, after the loop-closing BA {after:.2f} dB, "
          f"{moved} Gaussians moved, {len(update.poses)} keyframes updated")
    assert moved > 0 and after >= before - 0.5

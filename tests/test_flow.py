"""Flow backends on synthetic pairs with known motion: accuracy, use of the initial flow,
confidence on inconsistent pixels, weight loading and its errors."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from conftest import SPYNET, needs_spynet, tum_sources

from fgslam.config import load_config
from fgslam.data import open_dataset
from fgslam.flow import FlowResult, make_flow, make_flow_from_config, warp
from fgslam.flow.dis import DISFlow
from fgslam.flow.spynet import pyramid_depth
from fgslam.graph.grid import pool_flow
from fgslam.tracking.settings import TrackerSettings

needs_torchvision = pytest.mark.skipif(importlib.util.find_spec("torchvision") is None, reason="no torchvision")


def texture(seed: int = 0, size: int = 400) -> np.ndarray:
    """Multi-scale random RGB texture in [0, 1] (fine detail for accuracy, coarse for pyramids)."""
    rng = np.random.default_rng(seed)
    canvas = sum(cv2.GaussianBlur(rng.random((size, size, 3)).astype(np.float32), (0, 0), s) for s in (1.0, 3.0, 8.0))
    return ((canvas - canvas.min()) / (canvas.max() - canvas.min())).astype(np.float32)


def affine_pair(A: np.ndarray, width: int = 160, height: int = 120, offset: int = 120, seed: int = 0):
    """Crop of a texture and the same texture moved by ``p -> A[:, :2] p + A[:, 2]`` (crop coordinates);
    returns img1, img2 and the true flow."""
    canvas = texture(seed)
    o = np.array([offset, offset], dtype=np.float64)
    M = A.astype(np.float64).copy()
    M[:, 2] = A[:, :2] @ -o + A[:, 2] + o  # the same motion in canvas coordinates
    moved = cv2.warpAffine(canvas, M, canvas.shape[1::-1], flags=cv2.INTER_LINEAR)
    crop = (slice(offset, offset + height), slice(offset, offset + width))
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    points = np.stack([u, v], axis=-1)
    flow = (points @ A[:, :2].T + A[:, 2] - points).astype(np.float32)
    return canvas[crop].copy(), moved[crop].copy(), flow


def translation(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty]])


def similarity(angle_deg: float, scale: float, tx: float, ty: float, centre=(80.0, 60.0)) -> np.ndarray:
    return np.vstack([cv2.getRotationMatrix2D(centre, angle_deg, scale)]) + np.array([[0, 0, tx], [0, 0, ty]])


def median_epe(result: FlowResult, flow: np.ndarray, margin: int = 8) -> float:
    err = np.linalg.norm(result.flow - flow, axis=-1)
    return float(np.median(err[margin:-margin, margin:-margin]))


def check_result(result: FlowResult, shape) -> None:
    assert result.flow.shape == shape[:2] + (2,) and result.flow.dtype == np.float32
    assert result.confidence.shape == shape[:2] and result.confidence.dtype == np.float32
    assert np.all(np.isfinite(result.flow))
    assert result.confidence.min() >= 0.0 and result.confidence.max() <= 1.0


# ------------------------------------------------------------------------------------------- helpers

def test_compose_with_inverse_is_identity_for_smooth_flow():
    v, u = np.mgrid[0:60, 0:80].astype(np.float32)
    flow = np.stack([3 + 2 * np.sin(v / 15), -2 + 1.5 * np.cos(u / 20)], axis=-1).astype(np.float32)
    round_trip = warp.compose(warp.invert(flow), flow)
    assert np.abs(round_trip[5:-5, 5:-5]).max() < 0.05


def test_pyramid_depth_follows_original_size_rule():
    assert [pyramid_depth(h, w) for h, w in [(32, 32), (64, 32), (96, 128), (192, 256), (384, 512), (480, 640)]] \
        == [1, 2, 3, 4, 5, 6]


# ----------------------------------------------------------------------------------------------- DIS

@pytest.mark.parametrize("preset", ["medium", "fine"])
def test_dis_recovers_a_similarity_warp(preset):
    img1, img2, flow = affine_pair(similarity(2.0, 1.02, 4.0, -3.0))
    result = make_flow("dis", preset=preset)(img1, img2)
    check_result(result, img1.shape)
    assert median_epe(result, flow) < 0.3


def moving_square_pair(shift: float, width: int = 160, height: int = 120):
    """A textured square moved right by `shift` px over a still textured background: a motion edge, as a
    near object's edge is under parallax. Returns img1, img2 and the true flow."""
    background, square = texture(0)[:height, :width], texture(1)[100:156, 100:156]
    x0, y0, size = 48, 32, 56
    img1, img2 = background.copy(), background.copy()
    img1[y0:y0 + size, x0:x0 + size] = square
    img2[y0:y0 + size, x0 + int(shift):x0 + int(shift) + size] = square
    flow = np.zeros((height, width, 2), np.float32)
    flow[y0:y0 + size, x0:x0 + size, 0] = shift
    return img1, img2, flow


@pytest.mark.parametrize("shift", [2.0, 5.0])
def test_dis_fine_preset_keeps_the_pooled_flow_unbiased_at_a_motion_edge(shift):
    """The tracker reads the flow pooled on its grid: without the variational refinement, whose smoothness
    drags the flow across the edge, the fine preset's pooled error there is a fraction of medium's."""
    img1, img2, flow = moving_square_pair(shift)
    truth, _ = pool_flow(flow, np.ones(flow.shape[:2], np.float32), 8, 8)

    def pooled_error(preset):
        result = make_flow("dis", preset=preset)(img1, img2)
        targets, weight = pool_flow(result.flow, result.confidence, 8, 8)
        return float((np.linalg.norm(targets - truth, axis=-1) * weight).sum() / weight.sum())

    fine, medium = pooled_error("fine"), pooled_error("medium")
    assert fine < 0.005 and fine < 0.5 * medium


def test_dis_needs_the_initial_flow_for_large_motion():
    img1, img2, flow = affine_pair(translation(45.0, 20.0))
    est = make_flow("dis", fb_check=False)
    assert median_epe(est(img1, img2), flow) > 10.0
    init = flow + np.float32([4.0, -3.0])
    assert median_epe(est(img1, img2, init), flow) < 0.5


@pytest.mark.parametrize("tum, pairs", tum_sources(((0, 3, 1, 7),), ((10, 13, 50, 56),)))
def test_dis_calls_do_not_depend_on_earlier_calls(tum, pairs):
    """OpenCV's DIS object carries state from an earlier seeded call into later calls given no
    initial flow (on real frames: a third of the pixels moved by > 1 px); each call must give what a
    fresh estimator gives."""
    ds = open_dataset(tum, size=[320, 240])
    img1, img2, other1, other2 = (ds[i].image for i in pairs)
    est = make_flow("dis", fb_check=False)
    alone = est(img1, img2).flow
    est(other1, other2, np.zeros(other1.shape[:2] + (2,), np.float32))
    np.testing.assert_array_equal(est(img1, img2).flow, alone)


def test_confidence_is_low_where_content_is_occluded_or_leaves_the_view():
    img1, img2, flow = affine_pair(translation(6.0, 0.0))
    img2[40:80, 60:100] = texture(seed=7)[:40, :40]  # an occluder: new content over the scene
    result = make_flow("dis")(img1, img2)
    occluded = np.zeros(img1.shape[:2], bool)
    occluded[44:76, 58:90] = True  # img1 pixels whose match is under the occluder (core)
    clear = np.zeros_like(occluded)
    clear[10:30, 10:140] = True
    assert result.confidence[occluded].mean() < 0.3 * result.confidence[clear].mean()
    assert result.confidence[clear].mean() > 0.5
    # The last 6 columns move out of img2 (up to a pixel of interpolation at the edge).
    assert result.confidence[:, -5:].max() == 0.0


def test_forward_backward_check_catches_what_photometry_alone_misses():
    img1, img2, flow = affine_pair(translation(6.0, 0.0))
    img2[40:80, 60:100] = texture(seed=7)[:40, :40]
    occluded = (slice(44, 76), slice(58, 90))
    with_fb = make_flow("dis")(img1, img2).confidence[occluded].mean()
    photo_only = make_flow("dis", fb_check=False)(img1, img2).confidence[occluded].mean()
    assert with_fb < photo_only


def test_a_pair_is_each_directions_consistency_check_at_half_the_cost():
    img1, img2, flow = affine_pair(translation(6.0, 0.0))
    img2[40:80, 60:100] = texture(seed=7)[:40, :40]
    dis = make_flow("dis")
    forward, backward = dis.pair(img1, img2)
    one_way = dis(img1, img2)
    np.testing.assert_array_equal(forward.flow, one_way.flow)      # same flow; its check is the other direction
    occluded, clear = (slice(44, 76), slice(58, 90)), (slice(10, 30), slice(10, 140))
    photo_only = make_flow("dis", fb_check=False)(img1, img2).confidence[occluded].mean()
    assert forward.confidence[occluded].mean() < 0.5 * photo_only
    assert abs(forward.confidence[clear].mean() - one_way.confidence[clear].mean()) < 0.02
    assert np.median(np.abs(backward.flow[20:100, 20:120] + [6.0, 0.0])) < 0.2   # img2 -> img1: 6 px left
    calls = []
    estimate = dis._estimate
    dis._estimate = lambda *a: calls.append(1) or estimate(*a)
    dis.pair(img1, img2)
    assert len(calls) == 2


def test_dis_rejects_unknown_preset_and_weights():
    with pytest.raises(ValueError, match="flow_preset"):
        make_flow("dis", preset="slow")
    with pytest.raises(ValueError, match="takes no weights"):
        make_flow("dis", weights="/some/file")


# -------------------------------------------------------------------------------------------- SPyNet

@needs_spynet
def test_spynet_recovers_a_small_similarity_warp():
    img1, img2, flow = affine_pair(similarity(1.0, 1.01, 2.5, -1.5), width=128, height=96)
    est = make_flow("spynet", weights=str(SPYNET), fb_check=False)
    result = est(img1, img2)
    check_result(result, img1.shape)
    assert median_epe(result, flow) < 0.3
    # Stopping one level early (flow at half resolution, upsampled) costs accuracy but still works.
    coarse = make_flow("spynet", weights=str(SPYNET), levels=2, fb_check=False)(img1, img2)
    assert median_epe(result, flow) < median_epe(coarse, flow) < 0.6


@needs_spynet
def test_spynet_refines_an_initial_flow_beyond_its_reach():
    img1, img2, flow = affine_pair(translation(24.0, -10.0), width=128, height=96)
    est = make_flow("spynet", weights=str(SPYNET), levels=2, fb_check=False)
    assert median_epe(est(img1, img2), flow) > 5.0
    init = flow + np.float32([2.0, 1.5])
    assert median_epe(est(img1, img2, init), flow) < 0.5


def test_spynet_missing_weights_name_the_file_and_key(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"modelL1_F\.t7.*tracking\.weights"):
        make_flow("spynet", weights=str(tmp_path))
    with pytest.raises(ValueError, match="flow_levels"):
        make_flow("spynet", weights=str(tmp_path), levels=7)


# ---------------------------------------------------------------------------------------------- RAFT

def random_raft_weights(path: Path, zero_head: bool = False) -> Path:
    """A RAFT-small state dict with seeded random weights; ``zero_head`` zeroes the flow head's last
    convolution so the network predicts no motion at all."""
    from fgslam.flow.torchvision_raft import raft_module

    torch.manual_seed(0)
    net = raft_module().raft_small(weights=None)
    if zero_head:
        head = net.update_block.flow_head.conv2
        torch.nn.init.zeros_(head.weight)
        torch.nn.init.zeros_(head.bias)
    torch.save(net.state_dict(), path)
    return path


@needs_torchvision
def test_raft_runs_through_the_interface_on_random_weights(tmp_path):
    weights = random_raft_weights(tmp_path / "raft_small_random.pth")
    img1, img2, _ = affine_pair(translation(3.0, 1.0), width=136, height=128)
    est = make_flow("raft", weights=str(weights), model="small", iters=2)
    check_result(est(img1, img2), img1.shape)


@needs_torchvision
def test_raft_composes_its_residual_with_the_initial_flow(tmp_path):
    weights = random_raft_weights(tmp_path / "raft_small_still.pth", zero_head=True)
    img1, img2, _ = affine_pair(translation(3.0, 1.0), width=136, height=128)
    est = make_flow("raft", weights=str(weights), iters=2, fb_check=False)
    assert np.abs(est(img1, img2).flow).max() < 1e-6
    init = np.full(img1.shape[:2] + (2,), 0.0, np.float32) + np.float32([3.0, -2.0])
    assert np.abs(est(img1, img2, init).flow - init).max() < 1e-5


@needs_torchvision
def test_raft_errors_name_the_weights_key(tmp_path):
    with pytest.raises(FileNotFoundError, match="tracking.weights"):
        make_flow("raft", weights=str(tmp_path / "missing.pth"))
    with pytest.raises(ValueError, match="flow_model"):
        make_flow("raft", weights=str(tmp_path / "missing.pth"), model="huge")


# -------------------------------------------------------------------------------- factory and inputs

def test_factory_rejects_unknown_backends_and_options():
    with pytest.raises(ValueError, match="tracking.flow"):
        make_flow("farneback")
    with pytest.raises(ValueError, match="unknown option"):
        make_flow("dis", levels=3)


def test_config_defaults_make_dis_fine():
    est = make_flow_from_config(TrackerSettings.from_config(load_config()["tracking"]))
    assert isinstance(est, DISFlow) and est.preset == "fine" and est.fb_check


def test_inputs_are_checked():
    est = make_flow("dis")
    img = np.zeros((40, 50, 3), np.float32)
    with pytest.raises(ValueError, match="init_flow"):
        est(img, img, np.zeros((40, 49, 2), np.float32))
    with pytest.raises(ValueError, match="img2"):
        est(img, img[..., 0])

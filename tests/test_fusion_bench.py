"""bench/fusion.py's scoring on a constructed scene: exact geometry must score zero error."""
import importlib.util
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from fgslam.config import load_config
from fgslam.data.base import Camera
from fgslam.priors import PriorOutput

_spec = importlib.util.spec_from_file_location("bench_fusion",
                                               Path(__file__).resolve().parents[1] / "bench" / "fusion.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

H, W, STRIDE, SCALE = 48, 64, 8, 1.7
CAMERA = Camera(50.0, 50.0, 31.5, 23.5, W, H)


def _pose(x):
    t = np.eye(4)
    t[0, 3] = x
    return t


def _scene(prior_depth):
    """A wall at tracker depth 2 (GT 2 * SCALE metres) seen by 5 keyframes moving sideways; the prior
    is used as it comes (DSPO scale/shift 1, 0)."""
    grid_prior = cv2.resize(prior_depth.astype(np.float32), (W // STRIDE, H // STRIDE), interpolation=cv2.INTER_AREA)
    keyframes = [SimpleNamespace(frame=i, image=np.zeros((H, W, 3), np.float32), pose=_pose(0.02 * i),
                                 disparity=np.full((H // STRIDE, W // STRIDE), 0.5), scale_shift=np.array([1.0, 0.0]),
                                 mono=grid_prior.astype(np.float64))
                 for i in range(5)]
    frames = [SimpleNamespace(index=i, depth=np.full((H, W), 2.0 * SCALE, np.float32)) for i in range(5)]
    dataset = type("D", (), {"camera": CAMERA, "__getitem__": lambda self, i: frames[i]})()
    result = SimpleNamespace(graph=SimpleNamespace(keyframes=keyframes))
    def prior(image, frame):
        return PriorOutput(prior_depth.astype(np.float32), "depth")
    return dataset, result, prior


def test_exact_geometry_scores_zero_and_a_wrong_prior_does_not():
    u = np.arange(W)[None].repeat(H, 0)
    wavy = 2.0 * (1.0 + 0.1 * np.sin(u / 5.0))      # the prior is up to 10 % off
    dataset, result, prior = _scene(wavy)
    cfg = load_config(None, ["fusion.neighbours=[-1,-2,1,2]", "fusion.weights=calibrated", "fusion.prior_align=global"])
    acc, totals = bench.evaluate(dataset, cfg, result, prior, SCALE)
    _, summary = bench.table(acc, totals)
    assert totals["gt"] == 5 * H * W
    assert sum(totals[s] for s in bench.SPLITS) == totals["gt"]
    assert summary["mv"]["proxy_depth_l1_m"] == pytest.approx(0.0, abs=1e-5)
    assert summary["mono"]["proxy_depth_l1_m"] > 0.05
    # on full-count pixels every mode but mono is the exact multi-view depth
    assert summary["confidence"]["l1_full_m"] == pytest.approx(0.0, abs=1e-5)
    assert summary["splatslam"]["l1_full_m"] == pytest.approx(0.0, abs=1e-5)
    assert summary["confidence"]["proxy_depth_l1_m"] < summary["confidence_linear"]["proxy_depth_l1_m"]
    # the other fusion.mono_stability setting gets its own row; it too is exact where every view agrees,
    # and where only some do it trusts this prior less: its ripple is fixed in the image, so the views'
    # priors disagree
    assert summary["confidence_stable"]["l1_full_m"] == pytest.approx(0.0, abs=1e-5)
    assert summary["confidence_stable"]["l1_partial_m"] < 0.8 * summary["confidence"]["l1_partial_m"]


def test_local_alignment_rows_separate_weights_from_the_prior():
    u = np.arange(W)[None].repeat(H, 0)
    warped = 2.0 * np.exp(0.1 * (u / W - 0.5))          # a smooth warp the local alignment removes
    dataset, result, prior = _scene(warped)
    cfg = load_config(None, ["fusion.neighbours=[-1,-2,1,2]"])   # defaults: agreement weights, local prior
    acc, totals = bench.evaluate(dataset, cfg, result, prior, SCALE)
    _, summary = bench.table(acc, totals)
    assert set(summary) == {"confidence", "splatslam", "mv", "mono", "confidence_linear", "confidence_global",
                            "splatslam_global", "mono_global", "confidence_linear_global", "confidence_stable"}
    assert summary["mono"]["proxy_depth_l1_m"] < 0.05 * summary["mono_global"]["proxy_depth_l1_m"]


def test_keyframe_scale_undoes_a_per_keyframe_scale_error():
    u = np.arange(W)[None].repeat(H, 0)
    dataset, result, prior = _scene(2.0 * (1.0 + 0.1 * np.sin(u / 5.0)))
    cfg = load_config(None, ["fusion.neighbours=[-1,-2,1,2]"])
    _, wrong = bench.table(*bench.evaluate(dataset, cfg, result, prior, 1.1 * SCALE))
    _, per_kf = bench.table(*bench.evaluate(dataset, cfg, result, prior, None))
    assert wrong["mv"]["proxy_depth_l1_m"] > 0.3
    assert per_kf["mv"]["proxy_depth_l1_m"] == pytest.approx(0.0, abs=1e-5)

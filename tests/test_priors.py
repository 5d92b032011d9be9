"""Monocular priors: interface, backends, alignment, simulation, cache, temporal stability."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import PYDNET, REPO, TUM_SHARED, TUM_SUBSET, needs_tum_shared, tum_sources
from scipy.stats import spearmanr

from fgslam.config import ConfigError
from fgslam.data.base import Frame
from fgslam.priors import (
    CachedPrior,
    MissingPackageError,
    PriorOutput,
    align_to_depth,
    best_constant_depth,
    depth_errors,
    fit_scale_shift,
    make_prior,
    prior_from_config,
    temporal_stability,
)
from fgslam.priors.simulated import SimulatedDistortion

BASE = yaml.safe_load((REPO / "configs" / "base.yaml").read_text())
INTR = (200.0, 200.0, 79.5, 59.5)   # 160x120 test camera


def room_depth(T_wc: np.ndarray, intr=INTR, hw=(120, 160)) -> np.ndarray:
    """Depth (z in the camera) of the inside of the box [-2,2]x[-1.5,1.5]x[-1,4] plus a cube."""
    fx, fy, cx, cy = intr
    v, u = np.mgrid[0:hw[0], 0:hw[1]].astype(np.float64)
    rays_c = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
    rays_w = rays_c @ T_wc[:3, :3].T
    origin = T_wc[:3, 3]
    best = np.full(hw, np.inf)
    for axis, lo, hi in ((0, -2.0, 2.0), (1, -1.5, 1.5), (2, -1.0, 4.0)):
        for wall in (lo, hi):
            t = (wall - origin[axis]) / rays_w[..., axis]
            best = np.where((t > 0) & (t < best), t, best)
    cube_lo, cube_hi = np.array([-0.6, 0.2, 2.0]), np.array([0.2, 1.0, 2.6])   # slab test
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (cube_lo - origin) / rays_w, (cube_hi - origin) / rays_w
    near, far = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
    hit = (near < far) & (near > 0)
    best = np.where(hit & (near < best), near, best)
    return best.astype(np.float32)     # rays_c has z = 1, so the ray parameter is the depth


def pose(yaw: float = 0.0, t=(0.0, 0.0, 0.0), pitch: float = -0.3) -> np.ndarray:
    """Camera-to-world; the default pitch looks obliquely at the floor (y down) and a wall."""
    T = np.eye(4)
    c, s = np.cos(yaw + 0.5), np.sin(yaw + 0.5)
    cp, sp = np.cos(pitch), np.sin(pitch)
    T[:3, :3] = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    T[:3, 3] = np.asarray(t) + [-0.8, -0.5, -0.3]
    return T


def room_frame(index: int, T=None) -> Frame:
    T = pose(0.05 * index, (0.02 * index, 0.0, 0.0)) if T is None else T
    depth = room_depth(T)
    image = np.repeat((1.0 / depth)[..., None], 3, -1).astype(np.float32) / 2
    return Frame(index, 0.1 * index, image, depth, T)


def tum_frames(tum: Path, frames: str):
    from fgslam.data import open_dataset
    ds = open_dataset(tum, frames=frames)
    return [ds[i] for i in range(len(ds))]


# ---------------------------------------------------------------- output and alignment

def test_prior_output_depth_inverts_disparity_and_clips():
    out = PriorOutput(np.array([[2.0, 0.5], [0.0, -1.0]], np.float32), "disparity")
    d = out.depth()
    assert d.dtype == np.float32 and np.all(d > 0)
    assert d[0, 0] == pytest.approx(0.5) and d[0, 1] == pytest.approx(2.0)
    assert d[1, 0] == pytest.approx(1e3 / 2.0) and d[1, 1] == pytest.approx(1e3 / 2.0)
    assert PriorOutput(np.array([[3.0, -1.0]], np.float32), "depth").depth()[0, 1] > 0
    with pytest.raises(ValueError, match="kind"):
        PriorOutput(np.ones((2, 2), np.float32), "inverse")
    with pytest.raises(ValueError, match="float32"):
        PriorOutput(np.ones((2, 2)), "depth")


def test_alignment_recovers_affine_prior_in_its_space():
    gt = room_depth(pose())
    x = np.random.default_rng(0).normal(size=500)
    assert fit_scale_shift(x, 2.5 * x - 0.7) == pytest.approx((2.5, -0.7))
    disp_prior = (3.0 / gt + 0.2).astype(np.float32)
    assert depth_errors(align_to_depth(disp_prior, "disparity", gt), gt)["absrel"] < 1e-5
    depth_prior = (0.1 * gt + 4.0).astype(np.float32)
    assert depth_errors(align_to_depth(depth_prior, "depth", gt), gt)["absrel"] < 1e-5
    # aligning in the wrong space is measurably worse: the space matters
    assert depth_errors(align_to_depth(disp_prior, "depth", gt), gt)["absrel"] > 0.01


def test_best_constant_depth_minimises_absrel():
    gt = room_depth(pose())
    c = best_constant_depth(gt)
    grid = np.linspace(gt.min(), gt.max(), 2001)
    brute = min(np.mean(np.abs(g - gt) / gt) for g in grid)
    assert depth_errors(np.full_like(gt, c), gt)["absrel"] <= brute + 1e-6


# ---------------------------------------------------------------- pydnet

def test_pydnet_runs_on_the_committed_frames():
    prior = make_prior("pydnet", weights=PYDNET)
    frame = tum_frames(TUM_SUBSET, "0:1")[0]
    small = cv2.resize(frame.image, (320, 240), interpolation=cv2.INTER_AREA)
    out = prior(small, frame)
    assert out.value.shape == (240, 320) and out.value.dtype == np.float32
    assert out.kind == "disparity" and not out.metric and not out.simulated
    assert prior(frame.image, frame).value.shape == frame.depth.shape
    np.testing.assert_array_equal(prior(small).value, prior(small).value)


# The sign is a property of the sequence, not of any few frames: on frames 0-7 (the committed ones) the
# output ranks depth backwards (Spearman -0.4 to -0.6 on each), over frames 0-199 it rises with depth.
@needs_tum_shared
def test_pydnet_declares_reciprocal_of_its_depth_like_output_as_disparity():
    prior = make_prior("pydnet", weights=PYDNET)
    frames = tum_frames(TUM_SHARED, "0:200:20")
    small = cv2.resize(frames[0].image, (320, 240), interpolation=cv2.INTER_AREA)
    out = prior(small, frames[0])
    assert out.value.shape == (240, 320) and out.value.dtype == np.float32
    assert out.kind == "disparity" and not out.metric and not out.simulated
    rho = []
    for f in frames:
        out = prior(f.image, f)
        m = f.depth > 0
        rho.append(spearmanr(out.depth()[m][::10], f.depth[m][::10]).correlation)
    assert np.mean(rho) > 0.15 and np.mean(np.array(rho) > 0) >= 0.6, rho   # rises with depth
    np.testing.assert_array_equal(prior(small).value, prior(small).value)


@pytest.mark.parametrize("tum, selection, count", tum_sources(("0:8", 8), ("0:200:20", 10)))
def test_bench_pydnet_beats_constant_depth(tum, selection, count):
    tail = subprocess.run(
        [sys.executable, str(REPO / "bench" / "mono_prior.py"), "--data", str(tum), "--kind",
         "pydnet", "--weights", str(PYDNET), "--frames", selection, "--json"], capture_output=True,
        text=True, check=True, cwd=REPO).stdout.strip().splitlines()[-1]
    res = json.loads(tail)
    assert res["kind"] == "pydnet" and res["frames"] == count and res["space"] == "disparity"
    assert res["absrel"] < res["absrel_constant"]


def test_missing_weights_names_path_and_key(tmp_path):
    missing = tmp_path / "nope.tflite"
    with pytest.raises(FileNotFoundError, match="mono.weights") as err:
        make_prior("pydnet", weights=missing)
    assert str(missing) in str(err.value)


def test_pydnet_rejects_a_file_that_is_not_the_model(tmp_path):
    bogus = tmp_path / "model.tflite"
    bogus.write_bytes(b"not a flatbuffer at all" * 10)
    with pytest.raises(ValueError, match="not a TFLite model"):
        make_prior("pydnet", weights=bogus)


@pytest.mark.parametrize("kind, module", [("pydnet", "ai_edge_litert.interpreter"),
                                          ("dpt", "transformers")])
def test_missing_optional_package_names_the_extra(kind, module, monkeypatch, tmp_path):
    weights = PYDNET if kind == "pydnet" else tmp_path
    monkeypatch.setitem(sys.modules, module, None)     # makes `import module` fail
    with pytest.raises(MissingPackageError, match=r"pip install fgslam\[models\]"):
        make_prior(kind, weights=weights)


# ---------------------------------------------------------------- transformers

def save_tiny_dpt(folder: Path) -> Path:
    import torch

    from fgslam.priors.hf import _hide_broken_torchvision
    _hide_broken_torchvision()
    from transformers import DPTConfig, DPTForDepthEstimation, DPTImageProcessor
    torch.manual_seed(0)
    config = DPTConfig(hidden_size=32, num_hidden_layers=4, num_attention_heads=4,
                       intermediate_size=37, image_size=32, patch_size=16,
                       backbone_out_indices=[0, 1, 2, 3], neck_hidden_sizes=[16, 16, 32, 32],
                       fusion_hidden_size=16, reassemble_factors=[4, 2, 1, 0.5])
    DPTForDepthEstimation(config).save_pretrained(folder)
    DPTImageProcessor(size={"height": 64, "width": 64}, keep_aspect_ratio=False).save_pretrained(folder)
    return folder


def save_tiny_depth_anything(folder: Path) -> Path:
    import torch

    from fgslam.priors.hf import _hide_broken_torchvision
    _hide_broken_torchvision()
    from transformers import AutoModelForDepthEstimation, DepthAnythingConfig, Dinov2Config, DPTImageProcessor
    torch.manual_seed(0)
    backbone = Dinov2Config(image_size=32, patch_size=14, hidden_size=32, num_hidden_layers=2,
                            num_attention_heads=2, intermediate_size=37,
                            out_features=["stage1", "stage2"], reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32, patch_size=14,
                                 neck_hidden_sizes=[16, 32], fusion_hidden_size=16,
                                 head_hidden_size=8, reassemble_factors=[2, 1])
    AutoModelForDepthEstimation.from_config(config).save_pretrained(folder)
    DPTImageProcessor(size={"height": 56, "width": 70}, keep_aspect_ratio=False,
                      ensure_multiple_of=14, image_mean=[0.485, 0.456, 0.406],
                      image_std=[0.229, 0.224, 0.225]).save_pretrained(folder)
    return folder


@pytest.mark.parametrize("kind, save", [("dpt", save_tiny_dpt),
                                        ("depth_anything", save_tiny_depth_anything)])
def test_transformers_prior_runs_tiny_random_model(kind, save, tmp_path):
    pytest.importorskip("transformers")
    folder = save(tmp_path / kind)
    prior = make_prior(kind, weights=folder)
    image = np.random.default_rng(1).random((45, 61, 3), dtype=np.float32)
    out = prior(image)
    assert out.value.shape == (45, 61) and out.value.dtype == np.float32
    assert out.kind == "disparity" and not out.metric and not out.simulated
    assert np.isfinite(out.value).all() and out.value.std() > 0
    np.testing.assert_array_equal(out.value, prior(image).value)
    assert make_prior(kind, weights=folder, output="depth")(image).kind == "depth"


def test_transformers_prior_rejects_wrong_model_type_and_unknown_hub_id(tmp_path):
    pytest.importorskip("transformers")
    folder = save_tiny_dpt(tmp_path / "dpt")
    with pytest.raises(ValueError, match="'dpt' model.*depth_anything"):
        make_prior("depth_anything", weights=folder)
    with pytest.raises(FileNotFoundError, match="mono.allow_download"):
        make_prior("dpt", weights="no-such-org/no-such-depth-model")
    with pytest.raises(FileNotFoundError, match="config.json"):
        make_prior("dpt", weights=tmp_path)
    with pytest.raises(ValueError, match="mono.weights"):
        make_prior("dpt")


# ---------------------------------------------------------------- files

def test_files_prior_matches_index_and_timestamp_stems(tmp_path):
    a = np.arange(12, dtype=np.float32).reshape(3, 4) + 1
    np.save(tmp_path / "00003.npy", a)
    cv2.imwrite(str(tmp_path / "frame000004.png"), (a * 1000).astype(np.uint16))
    np.save(tmp_path / "1305031229.528748.npy", 2 * a)
    prior = make_prior("files", path=tmp_path, output="disparity", png_scale=1000.0)
    image = np.zeros((6, 8, 3), np.float32)
    out = prior(image, Frame(3, 0.0, image, None, None))
    assert out.kind == "disparity" and out.value.shape == (6, 8)
    np.testing.assert_allclose(out.value, cv2.resize(a, (8, 6), interpolation=cv2.INTER_LINEAR))
    native = np.zeros((3, 4, 3), np.float32)
    np.testing.assert_allclose(prior(native, Frame(4, 1.0, native, None, None)).value, a)
    by_time = Frame(9, 1305031229.528748, native, None, None)
    np.testing.assert_allclose(prior(native, by_time).value, 2 * a)
    with pytest.raises(FileNotFoundError, match="frame index 7"):
        prior(image, Frame(7, 5.0, image, None, None))
    np.save(tmp_path / "frame3.npy", a)
    with pytest.raises(FileNotFoundError, match="several files"):
        make_prior("files", path=tmp_path)(image, Frame(3, 0.0, image, None, None))
    with pytest.raises(FileNotFoundError, match="mono.path"):
        make_prior("files", path=tmp_path / "absent")


# ---------------------------------------------------------------- simulated

def simulated_options() -> dict:
    return dict(BASE["mono"]["simulated"])


def test_simulated_options_are_the_base_config_section_checked():
    params = make_prior("simulated", **simulated_options()).params
    assert isinstance(params, SimulatedDistortion) and params.scale_range == tuple(simulated_options()["scale_range"])
    with pytest.raises(ConfigError, match=r"mono.simulated.scale_range=\[5.0, 0.2\]: must be 0 < lo <= hi"):
        make_prior("simulated", **{**simulated_options(), "scale_range": [5.0, 0.2]})
    with pytest.raises(ConfigError, match="mono.simulated.noise=-0.1: must be >= 0"):
        make_prior("simulated", **{**simulated_options(), "noise": -0.1})


def test_simulated_is_deterministic_per_seed_and_frame():
    f3, f4 = room_frame(3), room_frame(4)
    a = make_prior("simulated", **simulated_options())
    b = make_prior("simulated", **simulated_options())
    out = a(f3.image, f3)
    assert out.simulated and out.kind == "disparity" and not out.metric
    np.testing.assert_array_equal(out.value, b(f3.image, f3).value)
    other_seed = make_prior("simulated", **{**simulated_options(), "seed": 1})
    assert not np.allclose(out.value, other_seed(f3.image, f3).value)
    f4_same_depth = Frame(4, 0.0, f3.image, f3.depth, None)
    assert not np.allclose(out.value, a(f3.image, f4_same_depth).value)
    with pytest.raises(ValueError, match="GT depth"):
        a(f4.image, Frame(4, 0.0, f4.image, None, None))


def test_simulated_without_distortions_is_exactly_affine_in_inverse_depth():
    clean = {**simulated_options(), "warp": 0.0, "noise": 0.0, "edge_blur": 0.0, "planes": 0}
    f = room_frame(2)
    out = make_prior("simulated", **clean)(f.image, f)
    assert depth_errors(align_to_depth(out.value, out.kind, f.depth), f.depth)["absrel"] < 1e-4


def aligned_absrel(prior, frames) -> float:
    errs = []
    for f in frames:
        out = prior(f.image, f)
        errs.append(depth_errors(align_to_depth(out.value, out.kind, f.depth), f.depth)["absrel"])
    return float(np.mean(errs))


def test_simulated_error_lands_in_configured_target_on_synthetic_room():
    lo, hi = simulated_options()["absrel_target"]
    err = aligned_absrel(make_prior("simulated", **simulated_options()),
                         [room_frame(i) for i in range(6)])
    assert lo <= err <= hi, err


@pytest.mark.parametrize("tum, selection", tum_sources(("0:8",), ("0:200:25",)))
def test_simulated_error_lands_in_configured_target_on_tum(tum, selection):
    lo, hi = simulated_options()["absrel_target"]
    err = aligned_absrel(make_prior("simulated", **simulated_options()), tum_frames(tum, selection))
    assert lo <= err <= hi, err


# ---------------------------------------------------------------- cache and config

class CountingPrior:
    """Wraps a prior and counts its predictions."""

    def __init__(self, prior):
        self.prior, self.calls = prior, 0
        self.kind, self.metric, self.simulated = prior.kind, prior.metric, prior.simulated

    def describe(self):
        return self.prior.describe()

    def __call__(self, image, frame=None):
        self.calls += 1
        return self.prior(image, frame)


def test_cached_prior_predicts_each_frame_once(tmp_path):
    counting = CountingPrior(make_prior("simulated", **simulated_options()))
    cached = CachedPrior(counting, tmp_path)
    f = room_frame(7)
    first = cached(f.image, f)
    again = CachedPrior(counting, tmp_path)(f.image, f)
    assert counting.calls == 1 and (tmp_path / "mono_priors" / "00007.npy").is_file()
    np.testing.assert_array_equal(first.value, again.value)
    assert again.simulated and again.kind == "disparity"
    with pytest.raises(ValueError, match="cache was made by"):
        CachedPrior(make_prior("simulated", **{**simulated_options(), "seed": 5}), tmp_path)
    with pytest.raises(ValueError, match="frame"):
        cached(f.image)


def test_prior_from_config(tmp_path):
    cfg = yaml.safe_load((REPO / "configs" / "base.yaml").read_text())
    assert prior_from_config(cfg) is None
    cfg["mono"]["kind"] = "simulated"
    assert prior_from_config(cfg).simulated
    assert isinstance(prior_from_config(cfg, run_dir=tmp_path), CachedPrior)
    cfg["mono"]["kind"] = "omnidata"
    with pytest.raises(ValueError, match="mono.kind"):
        prior_from_config(cfg)


# ---------------------------------------------------------------- temporal stability

def test_temporal_stability_of_consistent_and_broken_priors():
    Ti, Tj = pose(0.0, (0.0, 0.0, 0.0)), pose(0.08, (0.15, 0.05, 0.1))
    di, dj = room_depth(Ti), room_depth(Tj)
    agree, score = temporal_stability(di, dj, Ti, Tj, INTR)
    assert agree.shape == di.shape and agree.dtype == np.float32
    assert score > 0.97
    assert np.isnan(agree).any()                 # some pixels of i leave camera j's view
    # relative priors at arbitrary scales: aligned to references in the poses' units
    _, scaled = temporal_stability(3 * di, 0.2 * dj, Ti, Tj, INTR, reference_i=di, reference_j=dj)
    assert scaled > 0.97
    _, unaligned = temporal_stability(3 * di, 0.2 * dj, Ti, Tj, INTR)
    assert unaligned < 0.05
    # a prior that bulges a region of j disagrees exactly there
    bad = dj.copy()
    bad[30:90, 40:120] *= 1.3
    agree_bad, score_bad = temporal_stability(di, bad, Ti, Tj, INTR)
    assert score_bad < score - 0.2
    with pytest.raises(ValueError, match="equal"):
        temporal_stability(di, dj[:-1], Ti, Tj, INTR)


@pytest.mark.parametrize("tum, selection", tum_sources(("0:3",), ("10:13",)))
def test_temporal_stability_of_gt_depth_on_tum_confirms_pose_convention(tum, selection):
    from fgslam.data import open_dataset
    ds = open_dataset(tum, frames=selection)
    f0, f2 = ds[0], ds[2]
    intr = ds.camera.intrinsics
    _, score = temporal_stability(f0.depth, f2.depth, f0.pose, f2.pose, intr)
    _, swapped = temporal_stability(f0.depth, f2.depth, np.linalg.inv(f0.pose),
                                    np.linalg.inv(f2.pose), intr)
    assert score > 0.9 and swapped < score - 0.2, (score, swapped)

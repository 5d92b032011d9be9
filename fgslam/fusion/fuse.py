"""Confidence-weighted proxy depth (ConfidentSplat's contribution) and its ablation modes.

Per pixel of keyframe i, blend the multi-view depth D_mv (the tracker's inverse depths, upsampled
to mapping resolution) with the scale-aligned monocular prior by how many neighbouring keyframes
agree with D_mv: w_mv = n_i / N_key, D = w_mv * D_mv + (1 - w_mv) * D_mono. The count comes from
`fgslam.fusion.consistency` (the same code that splits DSPO's high/low-error pixels).

Modes (config `fusion.mode`): `confidence` (the paper), `splatslam` (hard switch: multi-view where
n >= 2, else mono), `mv` (multi-view where n >= 2, the rest masked), `mono` (scaled prior only).

Prior alignment (config `fusion.prior_align`, shared by every mode that uses the prior): `global`
is DSPO's one (theta, gamma) per keyframe; `local` (the default) also rescales the prior by a smooth
field fitted to the multi-view depth on pixels with n >= 2 (`fgslam.fusion.align`), because the
global fit leaves the prior's low-frequency warp, which is most of its error where it takes over.

Weights of `confidence` (config `fusion.weights`): `linear` is the paper's w_mv = n / N_key;
`calibrated` turns the count into an inverse-variance weight per count level measured on the
keyframe itself (`calibrated_weights`); `agreement` (the default) also uses the pixel's own
disagreement with the aligned prior (`agreement_weights`): the linear rule gives the prior most of
the weight at low counts even where the prior is the worse of the two (bench/fusion.py).

Temporal stability (config `fusion.mono_stability`, off by default as in the paper): the prior's
weight is multiplied by the fraction of neighbouring keyframes whose own aligned prior agrees with it
at the pixel (`prior_stability`, the same count run on the priors), and the two weights renormalised;
a prior that flickers between views then yields to the multi-view depth where a neighbour confirms it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import cv2
import numpy as np
import torch

from fgslam.errors import ConfigError
from fgslam.fusion.align import locally_aligned
from fgslam.fusion.consistency import consistency_count
from fgslam.settings import bounded

Mode = Literal["confidence", "splatslam", "mv", "mono"]
Weights = Literal["linear", "calibrated", "agreement"]
Alignment = Literal["global", "local"]
MODES, WEIGHTS, ALIGNMENTS = get_args(Mode), get_args(Weights), get_args(Alignment)
SPLATSLAM_MIN_COUNT = 2       # multi-view depth is trusted from this count on (Splat-SLAM's rule)
CALIBRATION_MIN_PIXELS = 50   # pixels a count level needs for its disagreement to be measured
GROSS_DISAGREEMENT = 3.0      # agreement weights: |log ratio| beyond this many top-level scales is gross
MAD_TO_SIGMA = 1.4826         # robust (median absolute) scale of a Gaussian


@dataclass(frozen=True)
class FusionSettings:
    """The `fusion:` config section (keys, defaults and meanings: configs/base.yaml)."""

    mode: Mode
    weights: Weights
    prior_align: Alignment
    mono_stability: bool
    eta: float = bounded(gt=0.0)
    neighbours: tuple[int, ...]


@dataclass
class FusedDepth:
    """Proxy depth of one keyframe and the maps that explain it (all (H, W), mapping resolution)."""

    depth: np.ndarray        # proxy depth, 0 where invalid
    count: np.ndarray        # n_i(p), int
    n_key: int               # neighbours actually tested
    w_mv: np.ndarray         # weight of the multi-view depth actually used
    mv_depth: np.ndarray     # upsampled multi-view depth (0 invalid)
    mono_depth: np.ndarray | None  # scale-aligned prior depth (0 invalid) or None


def upsample_disparity(disparity: np.ndarray, stride: int, height: int, width: int) -> np.ndarray:
    """Bilinear upsampling of a 1/stride grid disparity to (height, width).

    The tracker's grid pixel u is the block of image pixels [stride*u, stride*u + stride), centred at
    image x = stride*u + (stride-1)/2 (`fgslam.graph.grid.grid_intrinsics`), so image pixel x
    sits at grid coordinate (x - (stride-1)/2) / stride; disparity (not depth) is interpolated because
    it is linear in the image along planar surfaces and stays finite at far points.
    """
    h, w = disparity.shape
    half = (stride - 1) / 2.0
    xs = (np.arange(width, dtype=np.float32) - half) / stride
    ys = (np.arange(height, dtype=np.float32) - half) / stride
    map_x, map_y = np.meshgrid(np.clip(xs, 0, w - 1), np.clip(ys, 0, h - 1))
    return cv2.remap(disparity.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR)


def disparity_to_depth(disparity: np.ndarray, min_disparity: float = 1e-6) -> np.ndarray:
    valid = np.isfinite(disparity) & (disparity > min_disparity)
    return np.where(valid, 1.0 / np.where(valid, disparity, 1.0), 0.0).astype(np.float32)


def scale_mono(mono_depth: np.ndarray, theta: float, gamma: float) -> np.ndarray:
    """Depth of the prior after DSPO's alignment: inverse depth theta / D_mono + gamma."""
    return disparity_to_depth(theta / np.maximum(mono_depth, 1e-12) + gamma)


def fit_scale_shift(mono_depth: np.ndarray, target_depth: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Least-squares (theta, gamma) with theta / D_mono + gamma ~ 1 / target on `mask` pixels."""
    valid = mask & (target_depth > 0) & (mono_depth > 0)
    if valid.sum() < 10:
        raise ValueError("fit_scale_shift: fewer than 10 valid pixels to align the prior")
    a = np.stack([1.0 / mono_depth[valid], np.ones(valid.sum())], axis=1)
    (theta, gamma), *_ = np.linalg.lstsq(a, 1.0 / target_depth[valid], rcond=None)
    return float(theta), float(gamma)


def clean_depth(depth: np.ndarray, far_factor: float = 3.0, erode_px: int = 1,
                inpaint_px: int = 3) -> np.ndarray:
    """Splat-SLAM-style cleanup: drop far outliers, erode invalid borders, inpaint small holes.

    Far outliers (depth > far_factor * median) are where a prior or a weakly observed pixel runs
    off to the background; eroding the valid mask removes smeared depth edges; holes narrower
    than about 2 * inpaint_px are filled by normalised convolution (the mean of the valid
    neighbours, grown inwards), larger holes stay invalid. OpenCV's Telea inpainting was tried
    and returns garbage on float32 depth, hence this small filler.
    """
    valid = depth > 0
    if not valid.any():
        return depth
    valid &= depth < far_factor * np.median(depth[valid])
    if erode_px > 0:
        kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        valid = cv2.erode(valid.astype(np.uint8), kernel).astype(bool)
    out = np.where(valid, depth, 0.0).astype(np.float32)
    if inpaint_px > 0 and valid.any() and not valid.all():
        kernel = np.ones((2 * inpaint_px + 1, 2 * inpaint_px + 1), np.uint8)
        holes = cv2.morphologyEx(valid.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool) & ~valid
        filled, known = out.copy(), valid.astype(np.float32)
        for _ in range(2 * inpaint_px):
            if not (holes & (known == 0)).any():
                break
            total = cv2.blur(filled * known, (3, 3))
            weight = cv2.blur(known, (3, 3))
            grow = holes & (known == 0) & (weight > 0)
            filled[grow] = total[grow] / weight[grow]
            known[grow] = 1.0
        out = np.where(holes & (known > 0), filled, out).astype(np.float32)
    return out


def _log_ratio(mv_depth: np.ndarray, mono_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log(D_mv / D_mono) where both are valid (0 elsewhere), and that validity mask."""
    both = (mv_depth > 0) & (mono_depth > 0)
    log_ratio = np.zeros(mv_depth.shape)
    log_ratio[both] = np.log(mv_depth[both] / mono_depth[both])
    return log_ratio, both


def _per_level(stat, log_ratio: np.ndarray, both: np.ndarray, count: np.ndarray, n_key: int) -> np.ndarray:
    """stat(log ratios of the pixels of count n) for n = 0..N_key; NaN on levels with too few pixels."""
    out = np.full(n_key + 1, np.nan)
    for n in range(n_key + 1):
        pixels = both & (count == n)
        if pixels.sum() >= CALIBRATION_MIN_PIXELS:
            out[n] = stat(log_ratio[pixels])
    return out


def _ratio_to_top(values: np.ndarray, n_key: int) -> np.ndarray:
    """min(1, values[top] / values[n]) per level, top the highest measured level; unmeasured levels
    keep the paper's n / N_key; made non-decreasing in n (more agreeing views never mean less trust)."""
    weights = np.arange(n_key + 1) / max(n_key, 1)
    measured = np.flatnonzero(np.isfinite(values) & (values > 0))
    if measured.size:
        weights[measured] = np.minimum(1.0, values[measured[-1]] / values[measured])
    return np.maximum.accumulate(weights)


def calibrated_weights(mv_depth: np.ndarray, mono_depth: np.ndarray, count: np.ndarray, n_key: int) -> np.ndarray:
    """w_mv for each count level n = 0..N_key: inverse-variance weights measured on this keyframe.

    For two independent estimates the best linear blend gives the multi-view depth the weight
    s_mono^2 / (s_mono^2 + s_mv(n)^2). Their disagreement on the pixels of count n measures that
    denominator, E_n = mean(log(D_mv / D_mono)^2) = s_mv(n)^2 + s_mono^2 (bias included), and at the
    highest measured count the multi-view error is the smallest, so E_top ~ s_mono^2 and
    w_n = min(1, E_top / E_n). No GT is involved. A level with under CALIBRATION_MIN_PIXELS pixels
    keeps the paper's n / N_key.
    """
    log_ratio, both = _log_ratio(mv_depth, mono_depth)
    return _ratio_to_top(_per_level(lambda r: np.mean(r ** 2), log_ratio, both, count, n_key), n_key)


def agreement_weights(mv_depth: np.ndarray, mono_depth: np.ndarray, count: np.ndarray, n_key: int) -> np.ndarray:
    """Per-pixel w_mv from the count AND the pixel's disagreement d = log(D_mv / D_mono).

    Both estimates have small errors on most pixels and gross ones on a few (a wrong match for the
    multi-view depth, a wrong region for the prior), and the two cases need different weights:
    - agreeing pixels: the inverse-variance weight of `calibrated_weights`, from robust scales
      s_n = 1.4826 * median |d| per count level: w_in(n) = s_top^2 / s_n^2;
    - grossly disagreeing pixels (|d| > tau = GROSS_DISAGREEMENT * s_top): one of the two is wrong.
      The prior's gross-error rate does not depend on n, the multi-view one falls as n grows, and at
      the top level nearly all gross disagreements are the prior's. With rate_n the share of gross
      pixels at level n, the chance that the prior is the wrong one is rate_top / rate_n = w_out(n).
    w = p w_in(n) + (1 - p) w_out(n), with p = exp(-d^2 / (2 tau^2)) a soft inlier test. Everything
    is measured on this keyframe (no GT); levels too small to measure keep n / N_key.
    """
    log_ratio, both = _log_ratio(mv_depth, mono_depth)
    scales = _per_level(lambda r: MAD_TO_SIGMA * np.median(np.abs(r)), log_ratio, both, count, n_key)
    measured = np.flatnonzero(np.isfinite(scales) & (scales > 0))
    linear = (count / max(n_key, 1)).astype(np.float64)
    if not measured.size:
        return linear
    tau = GROSS_DISAGREEMENT * scales[measured[-1]]
    rates = _per_level(lambda r: np.mean(np.abs(r) > tau), log_ratio, both, count, n_key)
    w_in = _ratio_to_top(scales ** 2, n_key)
    w_out = np.arange(n_key + 1) / max(n_key, 1)
    for n in np.flatnonzero(np.isfinite(rates)):   # a level without gross pixels: no evidence against D_mv
        w_out[n] = min(1.0, rates[measured[-1]] / rates[n]) if rates[n] > 0 else 1.0
    w_out = np.maximum.accumulate(w_out)
    inlier = np.exp(-0.5 * (log_ratio / tau) ** 2)
    return np.where(both, inlier * w_in[count] + (1 - inlier) * w_out[count], linear)


def blend(mode: str, mv_depth: np.ndarray, mono_depth: np.ndarray | None, count: np.ndarray,
          n_key: int, weights: str = "linear", stability: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Proxy depth and the multi-view weight used, for one fusion mode (0 marks invalid).

    `weights` (mode confidence only): `linear` (the paper), `calibrated` (`calibrated_weights`) or
    `agreement` (`agreement_weights`); `stability` (mode confidence only, (H, W) in [0, 1] or None)
    scales the prior's weight 1 - w_mv before both are renormalised, on pixels with n > 0 only: where no
    neighbour confirms the multi-view depth, an unstable prior is still the better of the two."""
    if mode not in MODES:
        raise ConfigError(f"fusion.mode must be one of {', '.join(MODES)}, got '{mode}'")
    if weights not in WEIGHTS:
        raise ConfigError(f"fusion.weights must be one of {', '.join(WEIGHTS)}, got '{weights}'")
    mv_ok = mv_depth > 0
    if mono_depth is None:
        if mode == "mono":
            raise ConfigError("fusion.mode=mono needs a monocular prior (mono.kind is none)")
        mode = "mv"
    if mode == "mono":
        return mono_depth, np.zeros_like(mono_depth)
    if mode == "mv":
        keep = mv_ok & (count >= min(SPLATSLAM_MIN_COUNT, max(n_key, 1)))
        return np.where(keep, mv_depth, 0.0).astype(np.float32), keep.astype(np.float32)
    mono_ok = mono_depth > 0
    if mode == "splatslam":
        w = (mv_ok & (count >= SPLATSLAM_MIN_COUNT)).astype(np.float32)
    elif weights == "calibrated":
        w = calibrated_weights(mv_depth, mono_depth, count, n_key)[count].astype(np.float32) * mv_ok
    elif weights == "agreement":
        w = agreement_weights(mv_depth, mono_depth, count, n_key).astype(np.float32) * mv_ok
    else:
        w = (count / max(n_key, 1)).astype(np.float32) * mv_ok
    if stability is not None and mode == "confidence":
        w_mono = (1.0 - w) * np.where(count > 0, np.clip(stability, 0.0, 1.0), 1.0)
        w = np.where(w + w_mono > 0, w / np.maximum(w + w_mono, 1e-12), 0.0).astype(np.float32)
    w = np.where(mono_ok, w, mv_ok.astype(np.float32) * (count > 0))
    depth = w * np.where(mv_ok, mv_depth, 0.0) + (1.0 - w) * np.where(mono_ok, mono_depth, 0.0)
    return depth.astype(np.float32), w


def count_agreement(mv_depth: np.ndarray, pose: np.ndarray, neighbour_depths: list[np.ndarray],
                    neighbour_poses: list[np.ndarray], intrinsics, eta: float) -> tuple[np.ndarray, int]:
    """n_i(p) and N_key for numpy inputs (see `fgslam.fusion.consistency.consistency_count`)."""
    if not neighbour_depths:
        return np.zeros(mv_depth.shape, np.int64), 0
    count, n_key = consistency_count(
        torch.from_numpy(pose), torch.from_numpy(mv_depth),
        torch.from_numpy(np.stack(neighbour_poses)), torch.from_numpy(np.stack(neighbour_depths)),
        intrinsics, eta)
    return count.numpy(), n_key


def fuse_counted(mode: str, mv_depth: np.ndarray, mono_depth: np.ndarray | None, count: np.ndarray,
                 n_key: int, cleanup: bool = True, weights: str = "linear",
                 stability: np.ndarray | None = None) -> FusedDepth:
    """Proxy depth of one mode once the count is known (the ablation shares one count)."""
    depth, w_mv = blend(mode, mv_depth, mono_depth, count, n_key, weights, stability)
    if cleanup:
        depth = clean_depth(depth)
    return FusedDepth(depth=depth, count=count, n_key=n_key, w_mv=w_mv, mv_depth=mv_depth, mono_depth=mono_depth)


@dataclass
class FusionInputs:
    """What every fusion mode of one keyframe starts from (mapping resolution)."""

    mv_depth: np.ndarray             # upsampled multi-view depth (0 invalid)
    count: np.ndarray                # n_i(p)
    n_key: int                       # neighbours actually tested
    prior_depth: np.ndarray | None   # the prior's raw relative depth, None without a prior
    scale_shift: np.ndarray | None   # DSPO's (theta, gamma) of the keyframe, None if not fitted
    stability: np.ndarray | None = None  # `prior_stability`, when asked for and a prior exists


def aligned_prior(inputs: FusionInputs, align: str) -> np.ndarray | None:
    """The prior in the tracker's scale; None without a prior or a usable fit.

    `global`: DSPO's (theta, gamma) when the tracker fitted them, else a least-squares fit against
    the multi-view depth. `local`: that, then rescaled by a smooth field fitted to the multi-view
    depth on the pixels with n >= 2 (`fgslam.fusion.align`)."""
    if align not in ALIGNMENTS:
        raise ConfigError(f"fusion.prior_align must be one of {', '.join(ALIGNMENTS)}, got '{align}'")
    if inputs.prior_depth is None:
        return None
    fit = _prior_scale_shift(inputs.scale_shift, inputs.prior_depth, inputs.mv_depth)
    if fit is None:
        return None
    mono = scale_mono(inputs.prior_depth, *fit)
    if align == "local":
        mono = locally_aligned(mono, inputs.mv_depth, inputs.count >= SPLATSLAM_MIN_COUNT)
    return mono


def _prior_scale_shift(scale_shift, prior_depth: np.ndarray, mv_depth: np.ndarray) -> tuple[float, float] | None:
    """DSPO's (theta, gamma) when the tracker fitted them, else a least-squares fit of the prior to the
    multi-view depth; None when neither exists."""
    if scale_shift is not None and np.all(np.isfinite(scale_shift)):
        return float(scale_shift[0]), float(scale_shift[1])
    try:
        return fit_scale_shift(prior_depth, mv_depth, mv_depth > 0)
    except ValueError:
        return None


def _grid_prior_depth(kf, stride: int, height: int, width: int) -> np.ndarray | None:
    """Keyframe's grid prior aligned as `aligned_prior` does globally, upsampled like the multi-view depth;
    None without a prior or a fit."""
    fit = None if kf.mono is None else _prior_scale_shift(kf.scale_shift, kf.mono, disparity_to_depth(kf.disparity))
    if fit is None:
        return None
    theta, gamma = fit
    disparity = theta / np.maximum(kf.mono, 1e-12) + gamma
    return disparity_to_depth(upsample_disparity(disparity, stride, height, width))


def prior_stability(graph, k: int, neighbours: list[int], stride: int, camera, eta: float) -> np.ndarray | None:
    """(H, W) fraction of `neighbours` whose aligned prior agrees with keyframe k's own at each pixel.

    The consistency count of `fgslam.fusion.consistency` run on the priors instead of the multi-view depths
    (the tracker keeps every keyframe's prior on the grid, so no network runs again); None when k or
    all of its neighbours lack a prior."""
    h, w = camera.height, camera.width
    own = _grid_prior_depth(graph.keyframes[k], stride, h, w)
    others = [(i, _grid_prior_depth(graph.keyframes[i], stride, h, w)) for i in neighbours]
    others = [(i, d) for i, d in others if d is not None]
    if own is None or not others:
        return None
    count, n_key = count_agreement(own, graph.keyframes[k].pose, [d for _, d in others],
                                   [graph.keyframes[i].pose for i, _ in others],
                                   tuple(float(v) for v in camera.intrinsics), eta)
    return (count / max(n_key, 1)).astype(np.float32)


def fusion_inputs(graph, k: int, fusion: FusionSettings, stride: int, camera, prior, frame,
                  stability: bool | None = None) -> FusionInputs:
    """Keyframe k of a tracking `graph`: its grid disparity and those of its `fusion.neighbours`
    upsampled to the `camera`'s resolution, one consistency count, and the prior (`prior(image,
    frame)`, None for no prior); with `stability` (default `fusion.mono_stability`) the prior's
    temporal stability too."""
    kfs = graph.keyframes
    h, w = camera.height, camera.width
    intrinsics = tuple(float(v) for v in camera.intrinsics)
    def depth(i):
        return disparity_to_depth(upsample_disparity(kfs[i].disparity, stride, h, w))
    neighbours = [k + o for o in fusion.neighbours if o != 0 and 0 <= k + o < len(kfs)]
    kf, mv = kfs[k], depth(k)
    prior_depth = None if prior is None else np.asarray(prior(kf.image, frame).depth(), np.float64)
    count, n_key = count_agreement(mv, kf.pose, [depth(i) for i in neighbours], [kfs[i].pose for i in neighbours],
                                   intrinsics, fusion.eta)
    wanted = fusion.mono_stability if stability is None else stability
    stable = prior_stability(graph, k, neighbours, stride, camera, fusion.eta) \
        if wanted and prior is not None else None
    return FusionInputs(mv, count, n_key, prior_depth, kf.scale_shift, stable)


def proxy_depths(graph, k: int, fusion: FusionSettings, stride: int, camera, prior, frame,
                 modes=None) -> dict[str, FusedDepth]:
    """Proxy depth of keyframe k of a tracking `graph` for each of `modes` (default: `fusion.mode`).

    What the pipeline maps and the ablation benchmark scores: `fusion_inputs`, the prior aligned by
    `fusion.prior_align`, then one blend per mode with `fusion.weights`."""
    inputs = fusion_inputs(graph, k, fusion, stride, camera, prior, frame)
    mono = aligned_prior(inputs, fusion.prior_align)
    return {mode: fuse_counted(mode, inputs.mv_depth, mono, inputs.count, inputs.n_key,
                               weights=fusion.weights, stability=inputs.stability)
            for mode in (modes or (fusion.mode,))}

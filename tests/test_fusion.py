import numpy as np
import pytest

from fgslam.fusion.align import local_scale_field, locally_aligned
from fgslam.fusion.fuse import (
    CALIBRATION_MIN_PIXELS,
    GROSS_DISAGREEMENT,
    MAD_TO_SIGMA,
    FusionInputs,
    agreement_weights,
    aligned_prior,
    blend,
    calibrated_weights,
    clean_depth,
    count_agreement,
    fit_scale_shift,
    fuse_counted,
    scale_mono,
    upsample_disparity,
)


def test_upsample_reproduces_a_planar_disparity():
    # Disparity of a plane is affine in pixel coordinates; grid pixel u is the block centred at
    # image pixel stride * u + (stride - 1) / 2 (the tracker's grid_intrinsics).
    stride, h, w = 8, 6, 8
    half = (stride - 1) / 2
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    grid = 0.5 + 0.01 * (stride * u + half) + 0.02 * (stride * v + half)
    full = upsample_disparity(grid.astype(np.float32), stride, h * stride, w * stride)
    x, y = np.meshgrid(np.arange(w * stride), np.arange(h * stride))
    inner = (x >= half) & (x <= (w - 1) * stride + half) & (y >= half) & (y <= (h - 1) * stride + half)
    expected = 0.5 + 0.01 * x + 0.02 * y
    np.testing.assert_allclose(full[inner], expected[inner], rtol=1e-5)


def test_scale_shift_fit_recovers_affine_prior():
    rng = np.random.default_rng(0)
    true_depth = rng.uniform(1.0, 4.0, (20, 30))
    theta, gamma = 2.0, 0.1
    mono = theta / (1.0 / true_depth - gamma)  # so that theta / mono + gamma = 1 / depth
    got = fit_scale_shift(mono, true_depth, np.ones_like(true_depth, bool))
    np.testing.assert_allclose(got, (theta, gamma), rtol=1e-8)
    np.testing.assert_allclose(scale_mono(mono, *got), true_depth, rtol=1e-5)


def test_blend_modes_follow_their_rules():
    mv = np.array([[1.0, 1.0, 1.0, 0.0]], np.float32)
    mono = np.array([[2.0, 2.0, 2.0, 2.0]], np.float32)
    count = np.array([[0, 2, 4, 4]])
    n_key = 4
    conf, w = blend("confidence", mv, mono, count, n_key)
    np.testing.assert_allclose(w, [[0.0, 0.5, 1.0, 0.0]])
    np.testing.assert_allclose(conf, [[2.0, 1.5, 1.0, 2.0]])
    hard, _ = blend("splatslam", mv, mono, count, n_key)
    np.testing.assert_allclose(hard, [[2.0, 1.0, 1.0, 2.0]])
    mv_only, _ = blend("mv", mv, mono, count, n_key)
    np.testing.assert_allclose(mv_only, [[0.0, 1.0, 1.0, 0.0]])
    mono_only, _ = blend("mono", mv, mono, count, n_key)
    np.testing.assert_allclose(mono_only, mono)
    with pytest.raises(ValueError, match="fusion.mode"):
        blend("average", mv, mono, count, n_key)


def test_clean_depth_drops_far_outliers_and_fills_pinholes():
    depth = np.full((40, 40), 2.0, np.float32)
    depth[10, 10] = 0.0           # pinhole: filled
    depth[30, 30] = 100.0         # far outlier: removed (then a pinhole, filled)
    depth[:, :5] = 0.0            # wide invalid band: stays invalid
    out = clean_depth(depth)
    assert out[10, 10] == pytest.approx(2.0, rel=1e-3)
    assert out[30, 30] == pytest.approx(2.0, rel=1e-3)
    assert (out[:, :5] == 0).all()
    assert out.max() < 2.01


def test_fusion_prefers_consistent_multiview_depth():
    # A fronto-parallel wall at depth 2 seen by three cameras shifted sideways; one neighbour is
    # corrupted on the right half, so there the count drops and the prior gets weight.
    h, w, f = 24, 32, 30.0
    intr = (f, f, w / 2, h / 2)
    def pose(x):
        t = np.eye(4)
        t[0, 3] = x
        return t
    wall = np.full((h, w), 2.0)
    bad = wall.copy()
    bad[:, w // 2:] = 3.0
    mono = np.full((h, w), 2.2, np.float32)
    count, n_key = count_agreement(wall, pose(0.0), [wall, bad], [pose(0.05), pose(-0.05)], intr, eta=0.01)
    fused = fuse_counted("confidence", wall.astype(np.float32), mono, count, n_key, cleanup=False)
    assert fused.n_key == 2
    left, right = fused.count[:, 2:8], fused.count[:, w // 2 + 4: w - 4]
    assert (left == 2).all() and (right == 1).all()
    np.testing.assert_allclose(fused.depth[:, 2:8], 2.0, rtol=1e-6)
    np.testing.assert_allclose(fused.depth[:, w // 2 + 4: w - 4], 0.5 * 2.0 + 0.5 * 2.2, rtol=1e-6)


def _disagreeing(log_ratios, pixels=100):
    """mv / mono pairs whose log-ratio on count level n is +-log_ratios[n] (mean square = its square)."""
    count = np.repeat(np.arange(len(log_ratios)), pixels)[None]
    signs = np.where(np.arange(count.size) % 2 == 0, 1.0, -1.0)[None]
    mono = np.full(count.shape, 2.0)
    mv = mono * np.exp(signs * np.asarray(log_ratios)[count])
    return mv, mono, count


def test_calibrated_weights_are_the_inverse_disagreement_ratio():
    mv, mono, count = _disagreeing([0.4, 0.2, 0.1])
    np.testing.assert_allclose(calibrated_weights(mv, mono, count, 2), [0.0625, 0.25, 1.0], rtol=1e-9)


def test_calibrated_weights_never_drop_with_more_agreeing_views():
    mv, mono, count = _disagreeing([0.1, 0.2, 0.1])
    np.testing.assert_allclose(calibrated_weights(mv, mono, count, 2), [1.0, 1.0, 1.0])


def test_calibrated_weights_keep_the_paper_rule_on_unmeasured_levels():
    mv, mono, count = _disagreeing([0.4, 0.2, 0.1])
    mv[0, CALIBRATION_MIN_PIXELS // 2:100] = 0.0       # level 0 keeps too few valid pixels to be measured
    np.testing.assert_allclose(calibrated_weights(mv, mono, count, 3), [0.0, 0.25, 1.0, 1.0], rtol=1e-9)


def test_calibrated_confidence_prefers_the_better_estimate():
    # mv is right on every pixel but only half its neighbours agree; the prior is 20% off.
    mv, mono = np.full((1, 400), 2.0, np.float32), np.full((1, 400), 2.4, np.float32)
    count = np.tile([1, 2], 200)[None]
    linear, _ = blend("confidence", mv, mono, count, 4)
    calibrated, w = blend("confidence", mv, mono, count, 4, weights="calibrated")
    np.testing.assert_allclose(w, 1.0)                   # equal disagreement on both levels
    assert np.abs(calibrated - 2.0).max() < 1e-6 < np.abs(linear - 2.0).min()
    with pytest.raises(ValueError, match="fusion.weights"):
        blend("confidence", mv, mono, count, 4, weights="median")


def _levels(inlier, gross, pixels=100, gross_value=1.0):
    """mv / mono pairs per count level n: |log ratio| = inlier[n] on most pixels (alternating sign),
    = gross_value on the first gross[n] pixels of the level."""
    n_levels = len(inlier)
    count = np.repeat(np.arange(n_levels), pixels)[None]
    within = np.tile(np.arange(pixels), n_levels)[None]
    signs = np.where(within % 2 == 0, 1.0, -1.0)
    size = np.where(within < np.asarray(gross)[count], gross_value, np.asarray(inlier)[count])
    log_ratio = signs * size
    mono = np.full(count.shape, 2.0)
    return mono * np.exp(log_ratio), mono, count, log_ratio


def test_agreement_weights_follow_the_inlier_and_gross_error_model():
    inlier, gross = [0.2, 0.1, 0.05], [40, 20, 10]       # gross share 40 %, 20 %, 10 % per level
    mv, mono, count, log_ratio = _levels(inlier, gross)
    w = agreement_weights(mv, mono, count, 2)
    tau = GROSS_DISAGREEMENT * MAD_TO_SIGMA * 0.05      # median |d| of each level is its inlier size
    w_in = np.array([0.0625, 0.25, 1.0])                 # (s_top / s_n)^2
    w_out = np.array([0.25, 0.5, 1.0])                   # rate_top / rate_n
    p = np.exp(-0.5 * (log_ratio / tau) ** 2)
    np.testing.assert_allclose(w, p * w_in[count] + (1 - p) * w_out[count], rtol=1e-9)
    # a grossly disagreeing pixel at the lowest count takes the prior's share of gross errors there
    assert w[0, 0] == pytest.approx(0.25, abs=1e-4)


def test_agreement_weights_without_gross_errors_at_a_level_trust_it_like_calibrated():
    mv, mono, count, _ = _levels([0.1, 0.05], [0, 0])
    w = agreement_weights(mv, mono, count, 1)
    np.testing.assert_allclose(w, np.where(count == 0, 0.25, 1.0), atol=0.1)  # no gross pixels: w_out = 1, p ~ 0.9
    assert np.all(w[count == 0] < w[count == 1])


def test_agreement_confidence_prefers_multiview_where_it_is_confirmed():
    # mv is right on every pixel; the prior is 20 % off on every pixel of this keyframe
    mv, mono = np.full((1, 400), 2.0, np.float32), np.full((1, 400), 2.4, np.float32)
    count = np.tile([1, 2], 200)[None]
    depth, w = blend("confidence", mv, mono, count, 4, weights="agreement")
    np.testing.assert_allclose(w, 1.0)
    np.testing.assert_allclose(depth, 2.0, rtol=1e-6)


def test_local_scale_field_recovers_a_constant_factor_exactly():
    truth = np.random.default_rng(0).uniform(1.0, 3.0, (60, 80))
    trusted = np.zeros(truth.shape, bool)
    trusted[::3, ::3] = True
    field = local_scale_field(truth, 1.25 * truth, trusted)
    np.testing.assert_allclose(field, -np.log(1.25), atol=1e-9)


def test_local_alignment_removes_a_smooth_warp_and_falls_back_where_unsupported():
    h, w = 120, 160
    rng = np.random.default_rng(1)
    truth = rng.uniform(1.0, 3.0, (h, w))
    x = np.arange(w)[None].repeat(h, 0)
    warp = 0.1 * np.sin(2 * np.pi * x / w)               # the prior's low-frequency error (log)
    prior = truth * np.exp(warp)
    trusted = rng.random((h, w)) < 0.3
    aligned = locally_aligned(prior, truth, trusted)
    interior = np.s_[10:-10, 10:-10]
    err_local = np.abs(np.log(aligned / truth))[interior].mean()
    err_global = np.abs(warp)[interior].mean()
    assert err_local < 0.15 * err_global
    assert np.abs(local_scale_field(truth, prior, np.zeros((h, w), bool))).max() == 0.0


def test_aligned_prior_global_and_local():
    h, w = 60, 80
    truth = np.random.default_rng(2).uniform(1.0, 3.0, (h, w))
    raw = 1.0 / (0.5 / truth + 0.1)                       # so that 2 / raw - 0.2 = 1 / truth
    count = np.full((h, w), 3)
    inputs = FusionInputs(truth.astype(np.float32), count, 3, raw, np.array([2.0, -0.2]))
    np.testing.assert_allclose(aligned_prior(inputs, "global"), truth, rtol=1e-5)
    np.testing.assert_allclose(aligned_prior(inputs, "local"), truth, rtol=1e-5)
    off = FusionInputs(truth.astype(np.float32), count, 3, raw, np.array([2.2, -0.22]))  # 10 % off in scale
    np.testing.assert_allclose(aligned_prior(off, "local"), truth, rtol=1e-5)
    with pytest.raises(ValueError, match="fusion.prior_align"):
        aligned_prior(inputs, "pixelwise")


def test_stability_shifts_weight_from_an_unstable_prior_to_multiview_depth():
    mv = np.array([[1.0, 1.0, 1.0, 0.0, 1.0]], np.float32)
    mono = np.full((1, 5), 2.0, np.float32)
    count = np.array([[2, 2, 0, 0, 4]])
    stability = np.array([[1.0, 0.0, 0.0, 0.0, 0.5]], np.float32)
    depth, w = blend("confidence", mv, mono, count, 4, stability=stability)
    # stable prior: the paper's weights; unstable: all on mv where a neighbour confirms it; n = 0 or no
    # mv depth: the prior stays
    np.testing.assert_allclose(w, [[0.5, 1.0, 0.0, 0.0, 1.0]])
    np.testing.assert_allclose(depth, [[1.5, 1.0, 2.0, 2.0, 1.0]])
    # agreement weights can trust mv a little at n = 0; stability does not change that
    _, w_n0 = blend("confidence", mv, mono, count, 4, weights="agreement", stability=np.zeros((1, 5)))
    _, w_ref = blend("confidence", mv, mono, count, 4, weights="agreement")
    np.testing.assert_allclose(w_n0[count == 0], w_ref[count == 0])
    # w = 0.5 and stability 0.5: w / (w + (1 - w) * s) = 2/3
    _, w = blend("confidence", mv[:, :1], mono[:, :1], count[:, :1], 4, stability=np.array([[0.5]]))
    np.testing.assert_allclose(w, [[2.0 / 3.0]])
    # the ablation modes ignore it
    hard, _ = blend("splatslam", mv, mono, count, 4, stability=stability)
    np.testing.assert_allclose(hard, blend("splatslam", mv, mono, count, 4)[0])


def test_prior_stability_counts_neighbours_whose_prior_agrees():
    """Three keyframes looking at a plane at depth 2 from slightly different places; keyframe 2's
    prior is wrong on its left half, so keyframe 0 sees full agreement on the right half only."""
    from fgslam.data.base import Camera
    from fgslam.fusion.fuse import prior_stability
    from fgslam.graph import KeyframeGraph
    from fgslam.graph.grid import grid_intrinsics

    camera = Camera(40.0, 40.0, 31.5, 23.5, 64, 48)
    stride = 8
    graph = KeyframeGraph(grid_intrinsics(camera.intrinsics, stride))
    for k, x in enumerate((0.0, 0.01, -0.01)):
        pose = np.eye(4)
        pose[0, 3] = x
        mono = np.full((6, 8), 2.0)          # relative depth: the prior of a fronto-parallel plane
        if k == 2:
            mono[:, :4] = 3.0
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((48, 64, 3), np.float32), pose=pose,
                           disparity=np.full((6, 8), 0.5), mono=mono, scale_shift=np.array([1.0, 0.0]))
    stability = prior_stability(graph, 0, [1, 2], stride, camera, eta=0.01)
    assert stability.shape == (48, 64)
    np.testing.assert_allclose(stability[:, 40:56], 1.0)     # both neighbours agree (right half)
    np.testing.assert_allclose(stability[:, 4:24], 0.5)      # keyframe 2's wrong prior disagrees
    graph.keyframes[0].mono = None
    assert prior_stability(graph, 0, [1, 2], stride, camera, eta=0.01) is None

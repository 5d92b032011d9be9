"""Optimisation with the dense factors: smart vs explicit optima, DSPO scale/shift recovery, iSAM2.

Gauge (monocular: 7 dof): a tight PriorFactorPose3 holds pose 0 at the truth and a RangeFactorPose3 the
true distance between poses 0 and 1 (see factors.synthetic.gauge_factors); both are consistent with
the truth, so they fix the similarity gauge without biasing the optimum.
"""
import gtsam
import numpy as np
import pytest

from factors import DenseFlowFactor, MonoPrior, RobustKernel, init_scale_shift
from factors.synthetic import gauge_factors, make_window, perturb_pose, window_graph

SHAPE = (18, 24)
NUM_KEYFRAMES = 6
SPACING = 0.4          # 1.9 px parallax per keyframe step on this grid: depths well determined


def lm(graph, values, iterations=60):
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations)
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-24)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def initial_guess(window, seed=0, translation=0.05, rotation_deg=3.0, depth_error=0.2):
    """Poses moved 5 cm / 3 deg (pose 0 kept, it is held by the gauge prior), depths scaled by +-20%."""
    rng = np.random.default_rng(seed)
    values = gtsam.Values()
    for k, pose in enumerate(window.poses):
        values.insert(k, pose if k == 0 else perturb_pose(pose, translation, rotation_deg, rng))
    disparities = [d * rng.uniform(1 - depth_error, 1 + depth_error, d.shape) for d in window.disparities]
    return values, disparities


def solve(window, formulation, robust=None, seed=0, **perturbation):
    values, disparities = initial_guess(window, seed, **perturbation)
    graph, depth_values, parts = window_graph(window, disparities, formulation, robust=robust)
    graph.push_back(gauge_factors(window))
    values.insert(depth_values)
    result = lm(graph, values)
    if formulation == "smart":
        depths = [part.depths_at(result)[0] for part in parts]
    else:
        depths = [part.disparity(result) for part in parts]
    return result, depths, parts


def pose_errors(window, result):
    """Per-pose (rotation rad, translation / scene scale) errors against the truth."""
    errors = [window.poses[k].between(result.atPose3(k)) for k in range(len(window.poses))]
    return (np.array([np.linalg.norm(e.rotation().ypr()) for e in errors]),
            np.array([np.linalg.norm(e.translation()) for e in errors]) / window.scene_scale)


def pose_difference(a, b, count):
    return max(np.abs(gtsam.Pose3.Logmap(a.atPose3(k).between(b.atPose3(k)))).max() for k in range(count))


def observed_pixels(parts, result):
    return [part.depths_at(result)[1] > 0 for part in parts]


@pytest.fixture(scope="module")
def exact_solutions():
    window = make_window(NUM_KEYFRAMES, 3, SHAPE, spacing=SPACING, seed=1)
    return window, solve(window, "smart"), solve(window, "explicit")


def test_exact_flow_recovers_truth_with_both_formulations(exact_solutions):
    window, (smart, smart_depths, parts), (explicit, explicit_depths, _) = exact_solutions
    for result in (smart, explicit):
        rotation, translation = pose_errors(window, result)
        assert rotation.max() < 1e-4 and translation.max() < 1e-4
    assert pose_difference(smart, explicit, NUM_KEYFRAMES) < 1e-6
    for mask, a, b, truth in zip(observed_pixels(parts, smart), smart_depths, explicit_depths,
                                 window.disparities):
        np.testing.assert_allclose(a[mask], b[mask], rtol=1e-6)
        np.testing.assert_allclose(a[mask], truth[mask], rtol=1e-4)


def test_noisy_flow_both_formulations_agree_at_noise_level():
    window = make_window(NUM_KEYFRAMES, 3, SHAPE, noise_px=0.5, spacing=SPACING, seed=2)
    smart, smart_depths, parts = solve(window, "smart")
    explicit, explicit_depths, _ = solve(window, "explicit")
    assert pose_difference(smart, explicit, NUM_KEYFRAMES) < 1e-6
    for mask, a, b in zip(observed_pixels(parts, smart), smart_depths, explicit_depths):
        np.testing.assert_allclose(a[mask], b[mask], rtol=1e-6)
    # noise level: the errors match the 0.5 px flow noise propagated through the reduced information
    graph, _, _ = window_graph(window, smart_depths, "smart")
    graph.push_back(gauge_factors(window))
    marginals = gtsam.Marginals(graph, smart)
    for k in range(1, NUM_KEYFRAMES):
        error = gtsam.Pose3.Logmap(window.poses[k].between(smart.atPose3(k)))
        sigma = 0.5 * np.sqrt(np.diag(marginals.marginalCovariance(k)))      # weights scale residuals
        assert np.all(np.abs(error) < 5 * sigma + 1e-9), (k, error / sigma)


def explicit_gradient(window, disparities, robust, poses: gtsam.Values, depths):
    """Max |gradient| of the explicit formulation at the given poses and depths."""
    graph, depth_values, parts = window_graph(window, disparities, "explicit", robust=robust)
    graph.push_back(gauge_factors(window))
    values = gtsam.Values(poses)
    for part, depth in zip(parts, depths):
        flat = depth.ravel()
        for c, key in enumerate(part.depth_keys):
            depth_values.update(key, flat[64 * c:64 * (c + 1)])
    values.insert(depth_values)
    return np.abs(graph.linearize(values).hessian()[1]).max()


def test_robust_optimum_is_explicit_stationary_point_with_outliers():
    """Huber on flow with 5% outliers. The smart optimum (poses and solved depths) is a stationary point
    of the explicit formulation, and closer to the truth than least squares. (Running the explicit LM
    here is slow: its robust depth chunks converge over many more iterations.)"""
    window = make_window(NUM_KEYFRAMES, 3, SHAPE, noise_px=0.1, spacing=SPACING, seed=4)
    rng = np.random.default_rng(5)
    for edges in window.edges.values():                 # 5% of the flow moved 8 px away
        for edge in edges:
            outlier = rng.uniform(size=edge.shape) < 0.05
            edge.target[outlier] += 8.0 * rng.choice([-1, 1], size=(int(outlier.sum()), 2))
    huber = RobustKernel("huber", 0.5)
    values, disparities = initial_guess(window)
    smart, depths, _ = solve(window, "smart", robust=huber)
    start = explicit_gradient(window, disparities, huber, values, disparities)
    assert explicit_gradient(window, disparities, huber, smart, depths) < 1e-6 * start
    least_squares, _, _ = solve(window, "smart")
    robust_rotation, robust_translation = pose_errors(window, smart)
    plain_rotation, plain_translation = pose_errors(window, least_squares)
    assert robust_rotation.max() < 0.5 * plain_rotation.max()
    assert robust_translation.max() < 0.5 * plain_translation.max()


def affine_mono(window, theta=0.7, gamma=0.05, seed=3):
    """Mono depth whose affine inverse is the true inverse depth, and a 70% low-error mask."""
    rng = np.random.default_rng(seed)
    monos = [theta / (d - gamma) for d in window.disparities]
    masks = [rng.uniform(size=d.shape) < 0.7 for d in window.disparities]
    return monos, masks


def test_dspo_stage_two_recovers_scale_and_shift(exact_solutions):
    """Poses fixed (DSPO's second objective): depths and (theta, gamma) per keyframe are optimised."""
    window = exact_solutions[0]
    monos, masks = affine_mono(window)
    _, disparities = initial_guess(window)
    fixed = {k: pose for k, pose in enumerate(window.poses)}
    values, factors = gtsam.Values(), []
    graph = gtsam.NonlinearFactorGraph()
    for i, edges in window.edges.items():
        values.insert(100 + i, np.array(init_scale_shift(disparities[i], monos[i], masks[i])))
        prior = MonoPrior(100 + i, monos[i], masks[i])
        factor = DenseFlowFactor(i, edges, window.intrinsics, disparities[i], prior=prior, fixed_poses=fixed)
        assert factor.keys == [100 + i]
        graph.add(factor.factor)
        factors.append(factor)
    result = lm(graph, values)
    for i, factor in enumerate(factors):
        np.testing.assert_allclose(result.atVector(100 + i), [0.7, 0.05], rtol=1e-6)
        disparity, information = factor.depths_at(result)
        np.testing.assert_allclose(disparity, window.disparities[i], rtol=1e-6)


def test_joint_mode_recovers_poses_and_scale_shift(exact_solutions):
    window = exact_solutions[0]
    monos, masks = affine_mono(window, theta=1.3, gamma=-0.02)
    values, disparities = initial_guess(window, seed=6)
    priors = {}
    for i in range(NUM_KEYFRAMES):
        priors[i] = MonoPrior(100 + i, monos[i], masks[i], alpha1=0.01, alpha2=1.0)
        values.insert(100 + i, np.array(init_scale_shift(disparities[i], monos[i], masks[i])))
    graph, _, _ = window_graph(window, disparities, "smart", priors=priors)
    graph.push_back(gauge_factors(window))
    result = lm(graph, values)
    rotation, translation = pose_errors(window, result)
    assert rotation.max() < 1e-4 and translation.max() < 1e-4
    for i in range(NUM_KEYFRAMES):
        np.testing.assert_allclose(result.atVector(100 + i), [1.3, -0.02], rtol=1e-4, atol=1e-6)


def test_isam2_converges_with_dense_factors(exact_solutions):
    window, (smart, _, _), _ = exact_solutions
    values, disparities = initial_guess(window, seed=7)
    graph, _, _ = window_graph(window, disparities, "smart")
    graph.push_back(gauge_factors(window))
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(1e-6)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    isam.update(graph, values)
    for _ in range(15):
        isam.update()
    estimate = isam.calculateEstimate()
    rotation, translation = pose_errors(window, estimate)
    assert rotation.max() < 1e-4 and translation.max() < 1e-4

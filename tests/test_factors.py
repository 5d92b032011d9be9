"""Derivatives and invariants of the factor library: analytic vs finite differences, Schur vs explicit."""
import gtsam
import numpy as np
import pytest

from factors import (
    DenseFlowFactor,
    DepthTerms,
    FlowEdge,
    MonoPrior,
    RobustKernel,
    build_reference_graph,
    init_scale_shift,
)
from factors.dense_flow import _relative_poses
from factors.kernels import linear_blocks, robust_arguments, solve_depths
from factors.reprojection import MAX_DISPARITY_RATIO, FlowBundle, pixel_rays
from factors.synthetic import make_window, perturb_pose

SHAPE = (12, 16)
STEP = 1e-6


def relative_error(analytic, numeric):
    return np.abs(analytic - numeric).max() / np.abs(numeric).max()


@pytest.fixture(scope="module")
def window():
    return make_window(4, 3, SHAPE, noise_px=0.3, seed=3)


def noisy_values(window, seed=0, scale=None):
    """True poses moved off the optimum so that residuals and gradients are non-zero."""
    rng = np.random.default_rng(seed)
    values = gtsam.Values()
    for k, pose in enumerate(window.poses):
        values.insert(k, perturb_pose(pose, 0.01, 0.5, rng))
    if scale is not None:
        values.insert(100, np.asarray(scale, dtype=float))
    return values


def mono_prior(window, i, seed=0, scale_key=100):
    rng = np.random.default_rng(seed)
    mono = 0.8 / (window.disparities[i] * rng.uniform(0.9, 1.1, SHAPE) - 0.02)
    return MonoPrior(scale_key, mono, rng.uniform(size=SHAPE) < 0.6, alpha1=0.3, alpha2=2.0)


def tangent_fd(function, values, key, dim):
    """Central differences of function(values) over the retraction of `key`."""
    columns = []
    for c in range(dim):
        shifted = []
        for sign in (1, -1):
            xi = np.zeros(dim)
            xi[c] = sign * STEP
            moved = gtsam.Values(values)
            if dim == 6:
                moved.update(key, values.atPose3(key).retract(xi))
            else:
                moved.update(key, values.atVector(key) + xi)
            shifted.append(np.asarray(function(moved)))
        columns.append((shifted[0] - shifted[1]) / (2 * STEP))
    return np.stack(columns, axis=-1)


def test_flow_residual_jacobians_match_finite_differences(window):
    i, values = 1, noisy_values(window)
    bundle = FlowBundle(window.edges[i], window.intrinsics, SHAPE, near_depth=0.03)
    d = window.disparities[i].ravel() * 1.05
    keys = [i] + [e.j_key for e in window.edges[i]]

    def evaluate(vals, depth=d):
        poses = np.stack([vals.atPose3(k).matrix() for k in keys])
        rot, t, adjoint = _relative_poses(poses)
        return bundle.terms(bundle.rotate_rays(rot), t, depth, pose_jacobians=True), adjoint

    (r, jd, jj), adjoint = evaluate(values)
    assert np.count_nonzero(r) > 0.5 * r.size
    numeric_d = np.zeros_like(jd)
    for sign in (1, -1):
        (rs, *_), _ = evaluate(values, d + sign * STEP)
        numeric_d += sign * rs / (2 * STEP)
    assert relative_error(jd, numeric_d) < 1e-6
    for e, key in enumerate(keys[1:]):
        numeric_j = tangent_fd(lambda v, e=e: evaluate(v)[0][0][e], values, key, 6)      # (2, P, 6)
        assert relative_error(np.moveaxis(jj[e], 0, -1), numeric_j) < 1e-6
    numeric_i = tangent_fd(lambda v: evaluate(v)[0][0], values, i, 6)                 # (E, 2, P, 6)
    analytic_i = -np.einsum("ekcp,ekl->ecpl", jj, adjoint)
    assert relative_error(analytic_i, numeric_i) < 1e-6


@pytest.mark.parametrize("robust", [None, RobustKernel("huber", 0.5), RobustKernel("cauchy", 0.5)])
def test_kernels_match_the_vectorised_terms(window, robust):
    """The numba kernels (the factor's hot path) against FlowBundle.terms + RobustKernel, invalid pixels included."""
    i, values = 1, noisy_values(window, seed=4)
    edges = list(window.edges[i])
    weight = edges[0].weight.copy()
    weight[::3] = 0.0                                    # unobserved rows
    edges[0] = FlowEdge(edges[0].j_key, edges[0].target, weight)
    bundle = FlowBundle(edges, window.intrinsics, SHAPE, near_depth=0.03)
    poses = np.stack([values.atPose3(k).matrix() for k in [i] + [e.j_key for e in edges]])
    rot, t, _ = _relative_poses(poses)
    q = bundle.rotate_rays(rot)
    d = window.disparities[i].ravel() * np.random.default_rng(0).uniform(0.9, 1.1, SHAPE[0] * SHAPE[1])
    shared = (bundle.target, bundle.weight, bundle.observed, np.array(window.intrinsics, dtype=float),
              bundle.near_depth, *robust_arguments(robust))

    r, jd, jj = bundle.terms(q, t, d, pose_jacobians=True)
    norm = np.hypot(r[:, 0], r[:, 1])
    w = np.ones_like(norm) if robust is None else robust.weight(norm)
    h_jj, g_j, b_j, hdd, gd = linear_blocks(rot, bundle.rays, t, d, *shared)
    jr = (jj * np.sqrt(w)[:, None, None]).reshape(len(edges), 6, -1)
    assert np.allclose(h_jj, jr @ jr.transpose(0, 2, 1), rtol=1e-10, atol=1e-12)
    assert np.allclose(g_j, np.einsum("ekcp,ecp->ek", jj, w[:, None] * r), rtol=1e-10, atol=1e-12)
    assert np.allclose(b_j, np.einsum("ekcp,ecp->ekp", jj, w[:, None] * jd), rtol=1e-10, atol=1e-12)
    assert np.allclose(hdd, np.sum(w[:, None] * jd * jd, axis=(0, 1)), rtol=1e-10, atol=1e-12)
    assert np.allclose(gd, np.sum(w[:, None] * jd * r, axis=(0, 1)), rtol=1e-10, atol=1e-12)
    assert np.count_nonzero(hdd) > 0.5 * hdd.size

    # the solve stops at a stationary point of each pixel's cost, and reports that cost
    none = np.zeros(0)
    solved, information, cost = solve_depths(rot, bundle.rays, t, d, *shared, none, none, 1e-4, 1e4, 200, 1e-12)
    r, jd = bundle.terms(q, t, solved, pose_jacobians=False)
    norm = np.hypot(r[:, 0], r[:, 1])
    w = np.ones_like(norm) if robust is None else robust.weight(norm)
    gradient = np.sum(w[:, None] * jd * r, axis=(0, 1))
    interior = solved > 1e-4 * (1 + 1e-9)             # at the lower bound the fit wants a point beyond infinity
    assert interior.mean() > 0.9
    assert np.abs(gradient[interior]).max() < 1e-6 * np.abs(np.sum(w[:, None] * jd * jd, axis=(0, 1))).max()
    loss = 0.5 * np.sum(r * r) if robust is None else np.sum(robust.loss(norm))
    assert cost == pytest.approx(loss, rel=1e-12)
    assert np.allclose(information, np.sum(w[:, None] * jd * jd, axis=(0, 1)), rtol=1e-10)


@pytest.mark.parametrize("robust", [None, RobustKernel("huber", 0.5), RobustKernel("cauchy", 0.5)])
def test_reference_factor_derivatives_match_finite_differences(window, robust):
    i = 2
    values = noisy_values(window, seed=1, scale=(0.75, 0.03))
    reference = build_reference_graph(i, window.edges[i], window.intrinsics, window.disparities[i] * 0.97,
                                      prior=mono_prior(window, i), robust=robust, first_depth_key=1000)
    values.insert(reference.initial)
    for index in range(reference.graph.size()):
        factor = reference.graph.at(index)
        jacobians, b = factor.linearize(values).jacobian()
        column = 0
        for key in factor.keys():
            dim = 6 if key < 100 else len(values.atVector(key))
            block = jacobians[:, column:column + dim]
            if robust is None:
                numeric = tangent_fd(lambda v, factor=factor: factor.unwhitenedError(v), values, key, dim)
                assert relative_error(block, numeric) < 1e-6, (index, key)
            else:       # exact-cost robust form: its gradient, not its residual, is the checked quantity
                numeric = tangent_fd(lambda v, factor=factor: factor.error(v), values, key, dim)
                assert relative_error(-block.T @ b, numeric) < 1e-6, (index, key)
            column += dim


CASES = {
    "flow": dict(prior=False, robust=None, fixed=()),
    "prior_joint": dict(prior=True, robust=None, fixed=()),
    "huber": dict(prior=False, robust=RobustKernel("huber", 0.3), fixed=()),
    "cauchy_prior": dict(prior=True, robust=RobustKernel("cauchy", 0.3), fixed=()),
    "dspo_stage2": dict(prior=True, robust=None, fixed=(0, 1, 2, 3)),
    "one_pose_fixed": dict(prior=False, robust=None, fixed=(1,)),
    "depth_terms": dict(prior=False, robust=None, fixed=(), terms=True),
    "prior_depth_terms_huber": dict(prior=True, robust=RobustKernel("huber", 0.3), fixed=(), terms=True),
}


def depth_terms(window, i, seed=0):
    """Measured inverse depths (2% noise) at a fifth of keyframe i's pixels."""
    rng = np.random.default_rng(seed)
    measured = window.disparities[i] * rng.normal(1.0, 0.02, SHAPE)
    return DepthTerms(measured, np.where(rng.uniform(size=SHAPE) < 0.2, 3.0, 0.0))


def smart_factor(window, case, i=1):
    values = noisy_values(window, seed=2, scale=(0.75, 0.03) if case["prior"] else None)
    fixed = {k: values.atPose3(k) for k in case["fixed"]}
    factor = DenseFlowFactor(i, window.edges[i], window.intrinsics, window.disparities[i] * 1.1,
                             prior=mono_prior(window, i) if case["prior"] else None, robust=case["robust"],
                             fixed_poses=fixed, depth_iterations=200,     # IRLS converges linearly
                             depth_terms=depth_terms(window, i) if case.get("terms") else None)
    return factor, values


@pytest.mark.parametrize("name", CASES)
def test_reduced_gradient_is_gradient_of_depth_minimised_cost(window, name):
    factor, values = smart_factor(window, CASES[name])
    jacobian, b = factor.factor.linearize(values).jacobian()
    gradient = -jacobian.T @ b
    column = 0
    for key in factor.keys:
        dim = 6 if key < 100 else 2
        numeric = tangent_fd(lambda v: factor.factor.error(v), values, key, dim)
        assert relative_error(gradient[column:column + dim], numeric) < 1e-6, key
        column += dim
    assert factor.factor.error(values) == pytest.approx(factor.cost(values), rel=1e-12)


@pytest.mark.parametrize("name", ["flow", "prior_joint", "dspo_stage2", "cauchy_prior"])
def test_smart_system_is_schur_complement_of_explicit_system(window, name):
    """At the smart factor's depths the explicit graph has the same cost, a zero depth gradient and,
    after eliminating its depth chunks, the smart factor's reduced system."""
    case = CASES[name]
    factor, values = smart_factor(window, case)
    jacobian, b = factor.factor.linearize(values).jacobian()
    reference = build_reference_graph(factor.pose_key_i, window.edges[factor.pose_key_i], window.intrinsics,
                                      window.disparities[factor.pose_key_i] * 1.1, prior=factor.prior,
                                      robust=factor.robust,
                                      fixed_poses={k: values.atPose3(k) for k in case["fixed"]},
                                      first_depth_key=1000)
    values.insert(reference.initial)
    solved = factor.disparity.ravel()
    for c, key in enumerate(reference.depth_keys):
        values.update(key, solved[64 * c:64 * (c + 1)])
    bounded = solved <= 1e-3 * np.median(window.disparities[factor.pose_key_i] * 1.1) * (1 + 1e-9)
    assert reference.graph.error(values) == pytest.approx(factor.cost(values), rel=1e-10)
    ordering = gtsam.Ordering()
    for key in factor.keys + reference.depth_keys:
        ordering.push_back(key)
    hessian, gradient = reference.graph.linearize(values).hessian(ordering)
    n = jacobian.shape[1]
    free = n + np.flatnonzero(~bounded & (factor.information.ravel() > 0))   # the eliminated depths
    assert np.abs(gradient[free]).max() < 1e-8 * np.abs(gradient[:n]).max()
    assert relative_error(-jacobian.T @ b, -gradient[:n]) < 1e-6     # hessian() gives -gradient
    if case["robust"] is None:      # the explicit robust form uses a different (but exact-cost) Hessian
        h_xd, h_dd = hessian[:n, free], hessian[np.ix_(free, free)]
        schur = hessian[:n, :n] - h_xd @ np.linalg.solve(h_dd, h_xd.T)
        assert relative_error(jacobian.T @ jacobian, schur) < 1e-6


def test_invalid_pixels_contribute_nothing_and_stay_finite(window):
    i, values = 0, noisy_values(window)
    edges = window.edges[i]
    behind = np.full(SHAPE + (2,), 5.0)
    broken = [FlowEdge(edges[0].j_key, np.where(np.arange(SHAPE[1]) % 2 == 0, np.nan, 3.0)[None, :, None]
                       * np.ones(SHAPE + (2,)), edges[0].weight)]
    plain = DenseFlowFactor(i, edges[1:], window.intrinsics, window.disparities[i])
    zero_weight = DenseFlowFactor(i, [FlowEdge(edges[0].j_key, behind, np.zeros(SHAPE))] + edges[1:],
                                  window.intrinsics, window.disparities[i])
    off_image = DenseFlowFactor(i, [FlowEdge(edges[0].j_key, -behind, np.ones(SHAPE))] + edges[1:],
                                window.intrinsics, window.disparities[i])
    assert zero_weight.cost(values) == pytest.approx(plain.cost(values), rel=1e-12)
    assert off_image.cost(values) == pytest.approx(plain.cost(values), rel=1e-12)
    # pose j placed inside the scene: points behind it or just in front of it must not count
    crowded = gtsam.Values(values)
    crowded.update(edges[0].j_key, gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 3.0])))
    for factor in (DenseFlowFactor(i, broken + edges[1:], window.intrinsics, window.disparities[i]),
                   DenseFlowFactor(i, edges, window.intrinsics, window.disparities[i])):
        jacobian, b = factor.factor.linearize(crowded).jacobian()
        assert np.all(np.isfinite(jacobian)) and np.all(np.isfinite(b))
        assert np.all(np.isfinite(factor.disparity)) and np.all(factor.disparity > 0)


def test_a_point_pulled_onto_camera_i_stops_at_the_disparity_bound():
    """A target at the epipole is best explained by a point at camera i's centre: its inverse depth must
    stop at MAX_DISPARITY_RATIO x the median instead of doubling every iteration (TUM reached 5e31)."""
    shape, intrinsics = (6, 8), (8.0, 8.0, 3.5, 2.5)
    rays = pixel_rays(intrinsics, shape)
    points_j = 2.0 * rays + np.array([[0.0], [0.0], [1.0]])        # depth 2 in i; j sits 1 behind i
    target = np.stack([8.0 * points_j[0] / points_j[2] + 3.5, 8.0 * points_j[1] / points_j[2] + 2.5], axis=1)
    target = target.reshape(shape + (2,))
    target[2, 3] = (3.5, 2.5)                                          # the epipole
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3())
    values.insert(1, gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, -1.0])))
    factor = DenseFlowFactor(0, [FlowEdge(1, target, np.ones(shape))], intrinsics, np.full(shape, 0.4),
                             fixed_poses={0: values.atPose3(0)})
    disparity, information = factor.depths_at(values)
    assert disparity[2, 3] == pytest.approx(MAX_DISPARITY_RATIO * 0.4)
    others = np.ones(shape, dtype=bool)
    others[2, 3] = False
    assert np.allclose(disparity[others], 0.5, rtol=1e-6)
    jacobian, b = factor.factor.linearize(values).jacobian()
    assert np.all(np.isfinite(information)) and np.all(np.isfinite(jacobian)) and np.all(np.isfinite(b))


def test_depth_accessors_follow_the_solve(window):
    i = 3
    values = gtsam.Values()
    for k, pose in enumerate(window.poses):
        values.insert(k, pose)
    exact = make_window(4, 3, SHAPE, seed=3)          # same geometry without flow noise
    factor = DenseFlowFactor(i, exact.edges[i], exact.intrinsics, exact.disparities[i] * 1.2)
    disparity, information = factor.depths_at(values)
    observed = information > 0
    assert observed.mean() > 0.6
    np.testing.assert_allclose(disparity[observed], exact.disparities[i][observed], rtol=1e-9)
    np.testing.assert_array_equal(factor.disparity, disparity)
    np.testing.assert_array_equal(factor.information, information)


def test_update_fixed_poses_changes_the_cost(window):
    values = noisy_values(window, scale=(0.75, 0.03))
    fixed = {k: window.poses[k] for k in range(4)}
    factor = DenseFlowFactor(1, window.edges[1], window.intrinsics, window.disparities[1],
                             prior=mono_prior(window, 1), fixed_poses=fixed)
    assert factor.keys == [100]
    before = factor.factor.error(values)
    factor.update_fixed_poses({k: values.atPose3(k) for k in range(4)})
    assert factor.factor.error(values) != pytest.approx(before)
    with pytest.raises(KeyError, match="not fixed"):
        factor.update_fixed_poses({7: window.poses[0]})


def test_init_scale_shift_recovers_affine_fit():
    rng = np.random.default_rng(0)
    disparity = rng.uniform(0.2, 0.5, (6, 8))
    mono = 0.7 / (disparity - 0.05)
    mask = rng.uniform(size=(6, 8)) < 0.5
    corrupted = np.where(mask, disparity, 10.0)
    assert init_scale_shift(corrupted, mono, mask) == pytest.approx((0.7, 0.05), rel=1e-10)
    with pytest.raises(ValueError, match="distinct"):
        init_scale_shift(disparity, mono, np.zeros((6, 8), bool))


def test_bad_inputs_raise_clear_errors(window):
    edges = window.edges[0]
    with pytest.raises(ValueError, match="target must be"):
        FlowEdge(1, np.zeros((4, 4)), np.ones((4, 4)))
    with pytest.raises(ValueError, match="weight must be finite"):
        FlowEdge(1, np.zeros((4, 4, 2)), -np.ones((4, 4)))
    with pytest.raises(ValueError, match="distinct"):
        DenseFlowFactor(0, edges + edges[:1], window.intrinsics, window.disparities[0])
    with pytest.raises(ValueError, match="grid"):
        DenseFlowFactor(0, edges, window.intrinsics, np.ones((5, 5)))
    with pytest.raises(ValueError, match="> 0"):
        DenseFlowFactor(0, edges, window.intrinsics, -window.disparities[0])
    with pytest.raises(ValueError, match="no variables"):
        DenseFlowFactor(0, edges, window.intrinsics, window.disparities[0],
                        fixed_poses={k: window.poses[k] for k in range(4)})
    with pytest.raises(ValueError, match="kind"):
        RobustKernel("tukey", 1.0)


# ---------------------------------------------------------------- constant-velocity motion prior

def test_constant_velocity_factor_jacobians_match_finite_differences():
    from factors.motion import constant_velocity_factor

    rng = np.random.default_rng(7)
    values = gtsam.Values()
    pose = gtsam.Pose3(gtsam.Rot3.Rodrigues(rng.normal(size=3)), rng.normal(size=3))
    for k in range(3):
        values.insert(k, pose)
        pose = pose.compose(gtsam.Pose3.Expmap(rng.normal(scale=0.3, size=6)))
    factor = constant_velocity_factor((0, 1, 2), 0.033, 0.05, gtsam.noiseModel.Unit.Create(6))
    jacobians, b = factor.linearize(values).jacobian()
    np.testing.assert_allclose(-b, factor.unwhitenedError(values))
    for column, key in enumerate(factor.keys()):
        numeric = tangent_fd(factor.unwhitenedError, values, key, 6)
        assert relative_error(jacobians[:, 6 * column:6 * column + 6], numeric) < 1e-6, key


def test_constant_velocity_factor_is_zero_at_constant_velocity_of_any_speed():
    from factors.motion import velocity_change

    start, omega, velocity = gtsam.Rot3.Rz(0.4), np.array([0.3, -0.2, 0.9]), np.array([1.5, 0.1, -0.7])

    def pose(t, scale=1.0):
        return gtsam.Pose3(start.compose(gtsam.Rot3.Expmap(scale * omega * t)), np.array([1.0, -2.0, 0.5]) +
                           scale * velocity * t)

    poses = tuple(pose(t) for t in (0.0, 0.04, 0.07))
    np.testing.assert_allclose(velocity_change(poses, 0.04, 0.03), 0.0, atol=1e-9)
    # Halving both velocities over the second interval: a change of minus half of each.
    second = gtsam.Pose3(poses[1].rotation().compose(gtsam.Rot3.Expmap(0.5 * omega * 0.03)),
                         poses[1].translation() + 0.5 * velocity * 0.03)
    np.testing.assert_allclose(velocity_change((poses[0], poses[1], second), 0.04, 0.03),
                               -0.5 * np.concatenate([omega, velocity]), atol=1e-9)


def test_depth_terms_pull_the_depths_to_their_targets_and_add_their_cost(window):
    i, values = 1, noisy_values(window, seed=4)
    plain = DenseFlowFactor(i, window.edges[i], window.intrinsics, window.disparities[i])
    target = np.full(SHAPE, 2.0 * np.median(window.disparities[i]))
    terms = DepthTerms(target, np.full(SHAPE, 50.0))
    held = DenseFlowFactor(i, window.edges[i], window.intrinsics, window.disparities[i], depth_terms=terms)
    free, _ = plain.depths_at(values)
    pulled, information = held.depths_at(values)
    assert np.abs(pulled - target).mean() < 0.1 * np.abs(free - target).mean()
    assert held.cost(values) > plain.cost(values)
    assert np.all(information >= 50.0 ** 2)
    # with a mono prior too: the combined quadratic keeps the exact cost (its constant included)
    prior = mono_prior(window, i, scale_key=None)
    both = DenseFlowFactor(i, window.edges[i], window.intrinsics, window.disparities[i], prior=prior,
                           depth_terms=terms)
    d, _ = both.depths_at(values)
    alpha, inverse_mono = prior.alpha(), prior.inverse_mono()
    prior_cost = 0.5 * np.sum((alpha * (d - inverse_mono)) ** 2) + 0.5 * np.sum((50.0 * (d - target)) ** 2)
    flow_only = DenseFlowFactor(i, window.edges[i], window.intrinsics, window.disparities[i], depth_iterations=1,
                                depth_tolerance=np.inf)
    flow_only.set_disparity(d)
    assert both.cost(values) == pytest.approx(prior_cost + flow_only.cost(values), rel=1e-9)

"""Custom GTSAM factors for dense flow bundle adjustment with a DSPO monocular prior.

Conventions: poses are `gtsam.Pose3` camera-to-world, tangents `[omega, v]` with right perturbation;
depths are inverse depths on the tracker grid; a scale/shift variable is a 2-vector `[theta, gamma]`.

Public API (stable):

    FlowEdge(j_key, target (H,W,2) pixel coords in keyframe j, weight (H,W) or (H,W,2) >= 0)
    MonoPrior(scale_key | None, mono_depth (H,W) > 0, low_error (H,W) bool, alpha1=0.01, alpha2=1.0,
              theta_gamma=(1.0, 0.0))        # prior inverse depth theta / mono_depth + gamma
    DepthTerms(inverse_depth (H,W), weight (H,W) >= 0)   # measured inverse depths, constant targets
    RobustKernel(kind 'huber' | 'cauchy', threshold)
    f = DenseFlowFactor(pose_key_i, edges, intrinsics (fx,fy,cx,cy) of the grid, disparity (H,W),
                        prior=None, robust=None, fixed_poses=None, *, depth_terms=None, depth_iterations=30,
                        depth_tolerance=1e-10, near_ratio=1e-2, eigen_tolerance=1e-11)
        f.factor                     gtsam.CustomFactor, keys f.keys = [i, j..., scale] minus fixed poses
        f.disparity, f.information   (H,W) depths and H_dd of the last solve
        f.depths_at(values)          (disparity, information) solved at `values`
        f.cost(values)               depth-minimised cost (== f.factor.error(values))
        f.set_disparity(d)           new warm start
        f.update_fixed_poses(dict)   new values of the poses held fixed (DSPO stage 2)
    init_scale_shift(disparity, mono_depth, mask) -> (theta, gamma)
    build_reference_graph(...same inputs..., first_depth_key=K) -> ReferenceGraph   (test oracle)

Residuals: flow `w * (target - Proj(T_wj^-1 T_wi K^-1 [p;1] / d))` per edge and pixel (robust kernel on
its 2-vector norm), prior `alpha * (d - (theta / D_mono + gamma))` with alpha2 on low-error pixels, depth
terms `weight * (d - inverse_depth)`.
Invalid observations (zero weight, non-finite target or target outside the image, point less than
near_ratio * median depth in front of camera j) contribute nothing.

Depths are solved by per-pixel Gauss-Newton to `depth_tolerance` (IRLS with a robust kernel, which
converges linearly: raise depth_iterations where exact depths matter), clamped to [1e-3, 1e3] x the
initial median inverse depth. BLAS runs single-threaded inside the factor (its products are small).

DSPO modes: stage 1 (poses + depths) is a factor without prior or with a fixed-theta_gamma prior;
stage 2 passes every pose in `fixed_poses` and optimises the scale key (depths are always inside);
joint mode has free poses and a scale key.
"""
from .dense_flow import DenseFlowFactor
from .depth_terms import DepthTerms
from .prior import MonoPrior, init_scale_shift
from .reference import ReferenceGraph, build_reference_graph
from .reprojection import FlowEdge
from .robust import RobustKernel

__all__ = ["DenseFlowFactor", "DepthTerms", "FlowEdge", "MonoPrior", "RobustKernel", "ReferenceGraph",
           "build_reference_graph", "init_scale_shift"]

"""DenseFlowFactor: one GTSAM factor per source keyframe, with its per-pixel depths eliminated inside.

Variable projection (DESIGN "The factor design"): for the poses and scale/shift that GTSAM hands in, the
factor (1) solves every pixel's inverse depth by an independent, vectorised 1-D Gauss-Newton (IRLS when
robust, mono-prior and depth terms included, d kept > 0), (2) linearises all residuals in one pass, (3) eliminates the
depths with the Schur complement of the diagonal depth block, and (4) returns a pseudo-residual `[e; c]`
with Jacobian `[R; 0]` where `R^T R` is the reduced Gauss-Newton matrix, `R^T e` the reduced gradient and
`c` makes `||[e; c]||^2 / 2` the true depth-minimised cost. GTSAM's LM and iSAM2 then see exact costs and
exact reduced Gauss-Newton steps on the poses and scale/shift only.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from threadpoolctl import ThreadpoolController

from .depth_terms import DepthTerms
from .kernels import linear_blocks, robust_arguments, solve_depths
from .prior import MonoPrior
from .reprojection import MAX_DISPARITY_RATIO, MIN_DISPARITY_RATIO, FlowBundle, FlowEdge
from .robust import RobustKernel

# The factor's BLAS products are small (at most ~32 x 6000): extra BLAS threads only contend for the
# cores (measured 5-8x slower per call on the shared 2-core machine), so calls run single-threaded.
_BLAS = ThreadpoolController()
_NO_PRIOR = np.zeros(0)


@dataclass
class _Solution:
    """Depths solved for one set of key values, and what the linearisation reuses from the solve."""

    fingerprint: bytes
    disparity: np.ndarray      # (P,)
    information: np.ndarray    # (P,) H_dd
    cost: float
    rot: np.ndarray            # (E, 3, 3) R_ji
    t: np.ndarray              # (E, 3)
    adjoint: np.ndarray        # (E, 6, 6) Ad(T_ji)
    prior_disparity: np.ndarray | None
    linear: tuple[np.ndarray, np.ndarray] | None = None   # (residual, jacobian)


def _relative_poses(poses: np.ndarray):
    """R_ji (E,3,3), t_ji (E,3) and Ad(T_ji) (E,6,6) in GTSAM [omega, v] order, for slots [i, j...]."""
    r_i, t_i = poses[0, :3, :3], poses[0, :3, 3]
    r_jt = poses[1:, :3, :3].transpose(0, 2, 1)
    rot = r_jt @ r_i
    t = np.einsum("eab,eb->ea", r_jt, t_i - poses[1:, :3, 3])
    skew = np.zeros(rot.shape)
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -t[:, 2], t[:, 1], -t[:, 0]
    skew -= skew.transpose(0, 2, 1)
    adjoint = np.zeros((len(rot), 6, 6))
    adjoint[:, :3, :3] = rot
    adjoint[:, 3:, 3:] = rot
    adjoint[:, 3:, :3] = skew @ rot
    return rot, t, adjoint


class DenseFlowFactor:
    """Dense flow reprojection (+ optional DSPO mono prior) of keyframe `pose_key_i` against `edges`.

    `f.factor` is the `gtsam.CustomFactor` to add to a graph; its keys are `[pose_key_i, edge j keys...,
    prior.scale_key]` minus the keys of `fixed_poses` (poses held constant, e.g. DSPO's second stage) and
    minus the scale key when there is none. Keys of `fixed_poses` that the factor does not use are
    ignored, so a window-wide dict can be passed. `disparity` is the initial inverse depth (warm start).
    Everything else (`disparity`, `information`, `depths_at`, `set_disparity`, `cost`, ...) is the
    solver's (`_DenseFlowSolver`).

    Each solve warm-starts from the depths of the last linearisation (not from rejected LM trials).

    Why two objects: the CustomFactor holds its error callback in C++, out of sight of Python's garbage
    collector. A callback bound to an object that also holds the CustomFactor makes a cycle that is
    never freed (every factor of every window and BA stayed in memory: ~28 MB per keyframe on a long
    run). The solver holds the callback's state and never the CustomFactor, so no such cycle exists.
    """

    def __init__(self, *args, **kwargs):
        self._solver = _DenseFlowSolver(*args, **kwargs)
        self.factor = gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(self._solver.residual_dim),
                                         self._solver.keys, self._solver._error_function)

    def __getattr__(self, name):
        return getattr(self.__dict__["_solver"], name)


class _DenseFlowSolver:
    """The state and the error function behind a `DenseFlowFactor` (its docstring says why apart)."""

    def __init__(self, pose_key_i: int, edges: list[FlowEdge], intrinsics, disparity: np.ndarray,
                 prior: MonoPrior | None = None, robust: RobustKernel | None = None,
                 fixed_poses: dict[int, gtsam.Pose3] | None = None, *, depth_terms: DepthTerms | None = None,
                 depth_iterations: int = 30, depth_tolerance: float = 1e-10, near_ratio: float = 1e-2,
                 eigen_tolerance: float = 1e-11):
        disparity = np.asarray(disparity, dtype=np.float64)
        if disparity.ndim != 2 or not np.all(np.isfinite(disparity)) or np.any(disparity <= 0):
            raise ValueError(f"DenseFlowFactor(pose_key_i={pose_key_i}): disparity must be (H, W), finite "
                             f"and > 0, got shape {disparity.shape}")
        if not edges:
            raise ValueError(f"DenseFlowFactor(pose_key_i={pose_key_i}): needs at least one FlowEdge")
        j_keys = [e.j_key for e in edges]
        if len(set(j_keys)) != len(j_keys) or pose_key_i in j_keys:
            raise ValueError(f"DenseFlowFactor(pose_key_i={pose_key_i}): edge keys must be distinct and differ "
                             f"from pose_key_i, got {j_keys}")
        for item in list(edges) + [t for t in (prior, depth_terms) if t is not None]:
            if item.shape != disparity.shape:
                raise ValueError(f"DenseFlowFactor(pose_key_i={pose_key_i}): {type(item).__name__} has grid "
                                 f"{item.shape}, disparity has {disparity.shape}")
        self.pose_key_i = pose_key_i
        self.shape = disparity.shape
        self.prior = prior
        self.depth_terms = depth_terms
        self.robust = robust
        self._iterations = depth_iterations
        self._tolerance = depth_tolerance
        self._eigen_tolerance = eigen_tolerance
        median_disparity = float(np.median(disparity))
        self._min_disparity = MIN_DISPARITY_RATIO * median_disparity
        self._max_disparity = MAX_DISPARITY_RATIO * median_disparity
        self._flow = FlowBundle(edges, intrinsics, self.shape, near_ratio / median_disparity)
        self._intrinsics = np.array([self._flow.fx, self._flow.fy, self._flow.cx, self._flow.cy])
        self._robust = robust_arguments(robust)
        if prior is not None:
            self._alpha = prior.alpha().ravel()
            self._inverse_mono = prior.inverse_mono().ravel()
        if depth_terms is not None:
            self._term_w2 = depth_terms.weight.ravel() ** 2
            self._term_d = depth_terms.inverse_depth.ravel()

        self._pose_keys = [pose_key_i] + j_keys
        fixed_poses = fixed_poses or {}
        self._fixed = {k: fixed_poses[k].matrix() for k in self._pose_keys if k in fixed_poses}
        variable_slots = [s for s, k in enumerate(self._pose_keys) if k not in self._fixed]
        self._scale_key = prior.scale_key if prior is not None else None
        keys = [self._pose_keys[s] for s in variable_slots]
        columns = [np.arange(6 * s, 6 * s + 6) for s in variable_slots]
        self._key_dims = [6] * len(keys)
        if self._scale_key is not None:
            keys.append(self._scale_key)
            columns.append(6 * len(self._pose_keys) + np.arange(2))
            self._key_dims.append(2)
        if not keys:
            raise ValueError(f"DenseFlowFactor(pose_key_i={pose_key_i}): every pose is fixed and there is no "
                             f"scale key: the factor would have no variables")
        self._columns = np.concatenate(columns)
        self.keys = keys
        self._anchor = disparity.ravel().copy()
        self._last: _Solution | None = None
        self.residual_dim = len(self._columns) + 1

    # ---- public accessors -------------------------------------------------------------------------
    @property
    def disparity(self) -> np.ndarray:
        """(H, W) inverse depths solved at the last error/linearisation call (the initial ones before)."""
        d = self._anchor if self._last is None else self._last.disparity
        return d.reshape(self.shape).copy()

    @property
    def information(self) -> np.ndarray:
        """(H, W) per-pixel depth information H_dd of the last solve (0 before any solve)."""
        if self._last is None:
            return np.zeros(self.shape)
        return self._last.information.reshape(self.shape).copy()

    def depths_at(self, values: gtsam.Values) -> tuple[np.ndarray, np.ndarray]:
        """(disparity, information), both (H, W), solved for the key values in `values`."""
        with _BLAS.limit(limits=1, user_api="blas"):
            solution = self._solution(values)
        return solution.disparity.reshape(self.shape).copy(), solution.information.reshape(self.shape).copy()

    def set_disparity(self, disparity: np.ndarray):
        """Replace the warm-start depths (e.g. after the tracker re-initialised them)."""
        disparity = np.asarray(disparity, dtype=np.float64)
        if disparity.shape != self.shape or not np.all(np.isfinite(disparity)) or np.any(disparity <= 0):
            raise ValueError(f"set_disparity: expected finite positive {self.shape}, got {disparity.shape}")
        self._anchor = disparity.ravel().copy()
        self._last = None

    def update_fixed_poses(self, fixed_poses: dict[int, gtsam.Pose3]):
        """New values for the poses that were fixed at construction (keys the factor does not hold fixed
        raise, since a factor's keys cannot change)."""
        unknown = [k for k in fixed_poses if k not in self._fixed]
        if unknown:
            raise KeyError(f"update_fixed_poses: keys {unknown} are not fixed in this factor "
                           f"(fixed: {sorted(self._fixed)})")
        self._fixed.update({k: p.matrix() for k, p in fixed_poses.items()})
        self._last = None

    def cost(self, values: gtsam.Values) -> float:
        """The depth-minimised cost min_d C(x, d) at `values` (equals `f.factor.error(values)`)."""
        with _BLAS.limit(limits=1, user_api="blas"):
            return self._solution(values).cost

    # ---- evaluation -------------------------------------------------------------------------------
    def _error_function(self, _factor, values: gtsam.Values, jacobians):
        with _BLAS.limit(limits=1, user_api="blas"):
            return self._evaluate(values, jacobians)

    def _evaluate(self, values: gtsam.Values, jacobians):
        solution = self._solution(values)
        if jacobians is None:
            residual = np.zeros(len(self._columns) + 1)
            residual[-1] = np.sqrt(2.0 * solution.cost)
            return residual
        if solution.linear is None:
            solution.linear = self._linearise(solution)
        self._anchor = solution.disparity
        residual, jacobian = solution.linear
        start = 0
        for index, dim in enumerate(self._key_dims):
            jacobians[index] = jacobian[:, start:start + dim]
            start += dim
        return residual

    def _read(self, values: gtsam.Values):
        poses = np.stack([self._fixed[k] if k in self._fixed else values.atPose3(k).matrix()
                          for k in self._pose_keys])
        if self._scale_key is not None:
            scale = np.asarray(values.atVector(self._scale_key), dtype=np.float64)
            if scale.shape != (2,):
                raise ValueError(f"scale/shift variable {self._scale_key} must be a 2-vector, got {scale.shape}")
        elif self.prior is not None:
            scale = np.array(self.prior.theta_gamma)
        else:
            scale = np.zeros(0)
        return poses, scale

    def _solution(self, values: gtsam.Values) -> _Solution:
        poses, scale = self._read(values)
        fingerprint = poses.tobytes() + scale.tobytes()
        if self._last is None or self._last.fingerprint != fingerprint:
            self._last = self._solve(fingerprint, poses, scale)
        return self._last

    def _solve(self, fingerprint: bytes, poses: np.ndarray, scale: np.ndarray) -> _Solution:
        """Per-pixel 1-D Gauss-Newton on the inverse depths (kernels.solve_depths)."""
        rot, t, adjoint = _relative_poses(poses)
        prior_d, alpha2 = _NO_PRIOR, _NO_PRIOR
        if self.prior is not None:
            prior_d = scale[0] * self._inverse_mono + scale[1]
            alpha2 = self._alpha ** 2
        target, weight2, offset = self._quadratic_terms(prior_d, alpha2)
        d, information, cost = solve_depths(
            rot, self._flow.rays, t, self._anchor, *self._kernel_flow(), target, weight2,
            self._min_disparity, self._max_disparity, self._iterations, self._tolerance)
        return _Solution(fingerprint, d, information, cost + offset, rot, t, adjoint,
                         None if self.prior is None else prior_d)

    def _quadratic_terms(self, prior_d: np.ndarray, alpha2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The per-pixel quadratic terms (mono prior, depth terms) as the one the kernel takes:
        `a (d - p)^2 + b (d - q)^2 = (a + b) (d - (a p + b q) / (a + b))^2 + a b (p - q)^2 / (a + b)`;
        returns (target, weight^2, half the constant summed over pixels)."""
        if self.depth_terms is None:
            return prior_d, alpha2, 0.0
        if self.prior is None:
            return self._term_d, self._term_w2, 0.0
        total = alpha2 + self._term_w2
        safe = np.where(total > 0, total, 1.0)
        target = np.where(total > 0, (alpha2 * prior_d + self._term_w2 * self._term_d) / safe, 0.0)
        offset = 0.5 * float(np.sum(alpha2 * self._term_w2 * (prior_d - self._term_d) ** 2 / safe))
        return target, total, offset

    def _kernel_flow(self):
        """The observation arguments the kernels share."""
        f = self._flow
        return (f.target, f.weight, f.observed, self._intrinsics, f.near_depth) + self._robust

    def _linearise(self, s: _Solution):
        """Reduced Gauss-Newton system at the solved depths, returned as pseudo residual and Jacobian."""
        d = s.disparity
        h_jj, g_j, b_j, hdd, gd = linear_blocks(s.rot, self._flow.rays, s.t, d, *self._kernel_flow())
        num_edges, num_pixels = b_j.shape[0], b_j.shape[2]

        n = 6 * (num_edges + 1) + (2 if self._scale_key is not None else 0)
        h = np.zeros((n, n))
        g = np.zeros(n)
        m = np.zeros((n, num_pixels))
        adjoint_t = s.adjoint.transpose(0, 2, 1)
        a = -adjoint_t @ h_jj                     # H_ij blocks (pose i rows, pose j columns)
        h[:6, :6] = np.sum(-a @ s.adjoint, axis=0)
        for e in range(num_edges):
            block = slice(6 * e + 6, 6 * e + 12)
            h[block, block] = h_jj[e]
            h[:6, block] = a[e]
            h[block, :6] = a[e].T
        g[:6] = -np.einsum("eab,eb->a", adjoint_t, g_j)
        g[6:6 * (num_edges + 1)] = g_j.ravel()
        m[:6] = -adjoint_t.transpose(1, 0, 2).reshape(6, 6 * num_edges) @ b_j.reshape(6 * num_edges, num_pixels)
        m[6:6 * (num_edges + 1)] = b_j.reshape(6 * num_edges, num_pixels)
        if s.prior_disparity is not None:
            rp = self._alpha * (d - s.prior_disparity)
            hdd = hdd + self._alpha ** 2
            gd = gd + self._alpha * rp
            if self._scale_key is not None:
                j_scale = np.stack([-self._alpha * self._inverse_mono, -self._alpha])
                h[-2:, -2:] = j_scale @ j_scale.T
                g[-2:] = j_scale @ rp
                m[-2:] = j_scale * self._alpha
        if self.depth_terms is not None:        # constant targets: they enter the depth block only
            hdd = hdd + self._term_w2
            gd = gd + self._term_w2 * (d - self._term_d)

        cols = self._columns
        h, g, m = h[np.ix_(cols, cols)], g[cols], m[cols]
        # a depth held at a bound (the fit wants it beyond infinity, or behind camera i's centre) stays
        # fixed to first order: it is not eliminated, and the reduced gradient is then the true one of the
        # depth-minimised cost
        at_bound = (((d <= self._min_disparity * (1 + 1e-9)) & (gd > 0))
                    | ((d >= self._max_disparity * (1 - 1e-9)) & (gd < 0)))
        eliminated = (hdd > 1e-12 * hdd.max()) & ~at_bound
        h_inv = np.divide(1.0, hdd, out=np.zeros_like(hdd), where=eliminated)
        reduced = h - (m * h_inv) @ m.T
        reduced = 0.5 * (reduced + reduced.T)
        gradient = g - m @ (h_inv * gd)
        eigenvalues, vectors = np.linalg.eigh(reduced)
        keep = eigenvalues > self._eigen_tolerance * max(eigenvalues[-1], 0.0)
        root = np.sqrt(eigenvalues[keep])
        jacobian = np.zeros((len(cols) + 1, len(cols)))
        jacobian[:len(cols)][keep] = root[:, None] * vectors[:, keep].T
        residual = np.zeros(len(cols) + 1)
        residual[:len(cols)][keep] = (vectors[:, keep].T @ gradient) / root
        residual[-1] = np.sqrt(max(0.0, 2.0 * s.cost - float(residual @ residual)))
        return residual, jacobian

"""What every GTSAM problem over the keyframe graph shares: the flow factors built from its edges, the
Levenberg-Marquardt solve, and the checks a solved update must pass before the graph takes it.

The frontend's window (fgslam/tracking/window.py) and the backend's BAs (fgslam/backend/problem.py) choose
the keyframes, edges, priors and gauge that go in; the factors, the solve and the checks are these. One
`DenseFlowFactor` per source keyframe with its out-edges (variable projection: the factor solves and
eliminates that keyframe's inverse depths, GTSAM sees only poses and scale/shift variables). An update that
diverges (non-finite cost, cost explosion, too few pixels with information) is rejected: the graph keeps its
previous state and the caller counts the event.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import gtsam
import numpy as np

from factors import DenseFlowFactor, DepthTerms, FlowEdge, MonoPrior, RobustKernel
from fgslam.graph.keyframe_graph import Edge, KeyframeGraph
from fgslam.graph.keys import pose_key


def flow_factor(graph: KeyframeGraph, i: int, edges: list[Edge], robust: float, prior: MonoPrior | None = None,
                fixed_poses: dict[int, gtsam.Pose3] | None = None,
                depth_terms: DepthTerms | None = None) -> DenseFlowFactor:
    """Keyframe i's flow factor over `edges` (its out-edges in the problem), starting from its current
    inverse depths, with a Huber kernel at `robust` grid pixels. `fixed_poses`: pose key -> the poses of
    the keyframes it sees that the problem holds; `prior` and `depth_terms` join its depth solve."""
    flow_edges = [FlowEdge(pose_key(e.j), e.target, e.weight) for e in edges]
    return DenseFlowFactor(pose_key(i), flow_edges, graph.intrinsics, graph.keyframes[i].disparity, prior=prior,
                           robust=RobustKernel("huber", robust), fixed_poses=fixed_poses or None,
                           depth_terms=depth_terms)


@dataclass
class Solution:
    values: gtsam.Values
    cost_before: float
    cost_after: float
    iterations: int               # LM iterations run


def solve_lm(nonlinear: gtsam.NonlinearFactorGraph, values: gtsam.Values, iterations: int) -> Solution:
    """GTSAM Levenberg-Marquardt from `values`, at most `iterations`. The final error evaluation leaves
    every flow factor's depths solved at the result."""
    cost_before = nonlinear.error(values)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(iterations))
    optimizer = gtsam.LevenbergMarquardtOptimizer(nonlinear, values, params)
    result = optimizer.optimize()
    return Solution(result, cost_before, nonlinear.error(result), int(optimizer.iterations()))


@dataclass(frozen=True)
class UpdateChecks:
    """When a solved update is unsound: its cost grew more than `max_cost_ratio` times (or is not finite),
    or a keyframe's depths are not finite or have information at fewer than `min_valid_fraction` of its
    pixels."""

    max_cost_ratio: float
    min_valid_fraction: float

    def reason(self, factors: Mapping[int, DenseFlowFactor], cost_before: float, cost_after: float) -> str:
        """Why the update must be rejected ('' if it is sound); the factors' depths are those solved at it."""
        if not (np.isfinite(cost_before) and np.isfinite(cost_after)):
            return "non-finite cost"
        if cost_after > self.max_cost_ratio * max(cost_before, 1e-12):
            return f"cost exploded ({cost_before:.3g} -> {cost_after:.3g})"
        for i, f in factors.items():
            reason = self.depth_problem(i, f)
            if reason:
                return reason
        return ""

    def depth_problem(self, i: int, f: DenseFlowFactor) -> str:
        """Why keyframe i's solved depths are unsound ('' if they are sound)."""
        if not np.all(np.isfinite(f.disparity)):
            return f"non-finite depths in keyframe {i}"
        if (f.information > 0).mean() < self.min_valid_fraction:
            return f"too few valid pixels in keyframe {i}"
        return ""

"""The global bundle-adjustment problem: every keyframe of the graph, every flow edge, one gauge.

One `DenseFlowFactor` per source keyframe with all of its out-edges (variable projection: the factor
solves and eliminates that keyframe's inverse depths, GTSAM sees only poses). Flow only, no mono
prior: the global BA corrects poses and depths from multi-view geometry; the frontend's DSPO stage
refits each keyframe's prior scale/shift when the keyframe is next in its window.

Gauge (a monocular flow problem is invariant to a rigid motion and a global scale of the world):
keyframe 0's pose is held by a tight prior and the scale by a tight range factor holding the distance
of keyframe 0 to an anchor keyframe (the first one at least half a median keyframe step away, so the
distance is well measured) at its value after normalisation. Both are ordinary factors, so the same
problem runs in LM and iSAM2 (whose linear systems must be fully determined).

Graph plug-ins (fgslam/plugins) add their depth terms inside the flow factors and their pose factors on
the problem's poses. A plug-in that fixes the scale replaces the range factor; one that fixes positions
replaces the translation of the pose-0 prior, whose rotation stays the gauge's (the world was mapped into
the plug-in's frame when the scale was fixed: PluginSet.fix_gauge).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors import DenseFlowFactor, DepthTerms, FlowEdge, RobustKernel
from fgslam.geometry import matrix_to_pose3, pose3_to_matrix
from fgslam.keys import pose_key
from fgslam.plugins import PluginSet
from fgslam.tracking.graph import Edge, KeyframeGraph

GAUGE_SIGMA = 1e-4          # of the pose-0 prior (rad, translation units) and of the scale range
FREE_SIGMA = 1e4            # of a gauge direction a plug-in holds instead


@dataclass(frozen=True)
class Gauge:
    anchor: int             # keyframe whose distance to keyframe 0 fixes the scale
    distance: float
    pose0: np.ndarray


@dataclass
class GlobalProblem:
    factors: dict[int, DenseFlowFactor]     # source keyframe -> its factor
    signatures: dict[int, bytes]            # source keyframe -> digest of its out-edges and depth terms
                                            # (iSAM2 replaces changed ones)
    gauge_graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values                    # current poses of all keyframes
    plugin_graph: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)

    def graph(self) -> gtsam.NonlinearFactorGraph:
        nonlinear = gtsam.NonlinearFactorGraph()
        nonlinear.push_back(self.gauge_graph)
        nonlinear.push_back(self.plugin_graph)
        for factor in self.factors.values():
            nonlinear.add(factor.factor)
        return nonlinear


def choose_gauge(graph: KeyframeGraph) -> Gauge:
    """Keyframe 0's pose and the scale anchor (module docstring)."""
    if len(graph.keyframes) < 2:
        raise ValueError("global BA needs at least 2 keyframes")
    centres = graph.poses[:, :3, 3]
    step = float(np.median(np.linalg.norm(np.diff(centres, axis=0), axis=1)))
    distances = np.linalg.norm(centres - centres[0], axis=1)
    far = np.flatnonzero(distances[1:] >= 0.5 * step) + 1
    anchor = int(far[0]) if len(far) else int(np.argmax(distances))
    if distances[anchor] <= 0:
        raise ValueError("global BA: every keyframe sits at keyframe 0's position, the scale has no anchor")
    return Gauge(anchor, float(distances[anchor]), graph.keyframes[0].pose.copy())


def gauge_factors(gauge: Gauge, held: frozenset[str] = frozenset()) -> gtsam.NonlinearFactorGraph:
    """The pose-0 prior and the scale range, less the directions plug-ins hold (`held`: "scale", "position")."""
    factors = gtsam.NonlinearFactorGraph()
    translation_sigma = FREE_SIGMA if "position" in held else GAUGE_SIGMA
    factors.add(gtsam.PriorFactorPose3(pose_key(0), matrix_to_pose3(gauge.pose0), gtsam.noiseModel.Diagonal.Sigmas(
        np.array([GAUGE_SIGMA] * 3 + [translation_sigma] * 3))))
    if not held & {"scale", "position"}:
        factors.add(gtsam.RangeFactorPose3(pose_key(0), pose_key(gauge.anchor), gauge.distance,
                                           gtsam.noiseModel.Isotropic.Sigma(1, GAUGE_SIGMA)))
    return factors


def edge_signature(edges: list[Edge], terms: DepthTerms | None = None) -> bytes:
    """Digest of a keyframe's out-edges (targets and weights) and depth terms: equal digests mean the same
    factor."""
    digest = hashlib.blake2b(digest_size=16)
    for e in edges:
        digest.update(np.int64(e.j).tobytes())
        digest.update(np.ascontiguousarray(e.target).tobytes())
        digest.update(np.ascontiguousarray(e.weight).tobytes())
    if terms is not None:
        digest.update(terms.inverse_depth.tobytes())
        digest.update(terms.weight.tobytes())
    return digest.digest()


def held_neighbours(graph: KeyframeGraph, active) -> list[int]:
    """Keyframes outside `active` that share an edge with it: held at their poses in a local BA."""
    active = set(active)
    linked = {e.j for i in active for e in graph.out_edges(i)}
    linked |= {i for (i, j) in graph.edges if j in active}
    return sorted(linked - active)


def local_gauge(held: list[int], graph: KeyframeGraph) -> gtsam.NonlinearFactorGraph:
    """Tight pose priors on the held keyframes: with two or more (apart), they fix pose and scale."""
    factors = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Isotropic.Sigma(6, GAUGE_SIGMA)
    for k in held:
        factors.add(gtsam.PriorFactorPose3(pose_key(k), matrix_to_pose3(graph.keyframes[k].pose), noise))
    return factors


def build_problem(graph: KeyframeGraph, gauge: Gauge | None, robust: float,
                  reuse: dict[int, tuple[bytes, DenseFlowFactor]] | None = None,
                  active=None, plugins: PluginSet | None = None) -> GlobalProblem:
    """Factors and initial values for the keyframes of `graph` at their current poses and depths.

    `active` (default: every keyframe) bounds the problem: only those keyframes move, and the keyframes
    they share an edge with are held at their poses by tight priors (they are the gauge then: pass
    `gauge=None`). Every edge with an active end is in, so the cost of a local BA depends on the window,
    not on the length of the video.

    `reuse` (source keyframe -> (signature, factor), built with the same `robust`): a factor whose
    out-edges are unchanged is taken as it is, keeping its solved depths (iSAM2 holds it already, and
    its cost at the current poses is then known without a new solve); where the tracker has since
    re-optimised that keyframe's depths, they become its warm start.

    `plugins` add their depth terms to the flow factors and their factors on the involved poses."""
    plugins = plugins if plugins is not None else PluginSet()
    if active is None:
        involved, held = [kf.id for kf in graph.keyframes], []
        gauge_graph = gauge_factors(gauge, plugins.fixes())
    else:
        active = set(active)
        held = held_neighbours(graph, active)
        involved = sorted(active | set(held))
        gauge_graph = local_gauge(held, graph)
    values = gtsam.Values()
    for k in involved:
        values.insert(pose_key(k), matrix_to_pose3(graph.keyframes[k].pose))
    kernel = RobustKernel("huber", robust)
    factors, signatures = {}, {}
    inside = set(involved)
    for k in involved:
        kf = graph.keyframes[k]
        edges = graph.out_edges(k)
        if active is not None:
            edges = [e for e in edges if e.j in inside and (k in active or e.j in active)]
        if not edges:
            continue
        terms = plugins.depth_terms(graph, k)
        signature = edge_signature(edges, terms)
        known = (reuse or {}).get(kf.id)
        if known is not None and known[0] == signature:
            factor = known[1]
            if not np.array_equal(factor.disparity, kf.disparity):
                factor.set_disparity(kf.disparity)
        else:
            flow_edges = [FlowEdge(pose_key(e.j), e.target, e.weight) for e in edges]
            factor = DenseFlowFactor(pose_key(kf.id), flow_edges, graph.intrinsics, kf.disparity, robust=kernel,
                                     depth_terms=terms)
        factors[kf.id], signatures[kf.id] = factor, signature
    plugin_graph = gtsam.NonlinearFactorGraph()
    for factor in plugins.pose_factors(graph, involved):
        plugin_graph.add(factor)
    return GlobalProblem(factors, signatures, gauge_graph, values, plugin_graph)


def check_solution(factors: dict[int, DenseFlowFactor], cost_before: float, cost_after: float,
                   max_cost_ratio: float, min_valid_fraction: float) -> str:
    """Why a solution must be rejected ('' if it is sound); the factors' depths are those solved at it."""
    if not (np.isfinite(cost_before) and np.isfinite(cost_after)):
        return "non-finite cost"
    if cost_after > max_cost_ratio * max(cost_before, 1e-12):
        return f"cost exploded ({cost_before:.3g} -> {cost_after:.3g})"
    for i, f in factors.items():
        if not np.all(np.isfinite(f.disparity)):
            return f"non-finite depths in keyframe {i}"
        if (f.information > 0).mean() < min_valid_fraction:
            return f"too few valid pixels in keyframe {i}"
    return ""


def solve_lm(problem: GlobalProblem, iterations: int) -> tuple[gtsam.Values, float, float, int]:
    """GTSAM Levenberg-Marquardt; returns (result, cost before, cost after, iterations run).
    The final error evaluation leaves every factor's depths solved at the result."""
    nonlinear = problem.graph()
    cost_before = nonlinear.error(problem.values)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(iterations))
    optimizer = gtsam.LevenbergMarquardtOptimizer(nonlinear, problem.values, params)
    result = optimizer.optimize()
    return result, cost_before, nonlinear.error(result), int(optimizer.iterations())


def write_back(graph: KeyframeGraph, factors: dict[int, DenseFlowFactor], result: gtsam.Values,
               active=None) -> None:
    """Poses from `result` and each factor's depths solved at `result` into the keyframe graph, for the
    `active` keyframes (default: all; a local BA's held keyframes keep their state)."""
    for kf in graph.keyframes:
        if active is not None and kf.id not in active:
            continue
        kf.pose = pose3_to_matrix(result.atPose3(pose_key(kf.id)))
        if kf.id in factors:
            disparity, _ = factors[kf.id].depths_at(result)
            kf.disparity = np.asarray(disparity, dtype=np.float64)

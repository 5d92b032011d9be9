"""The global bundle-adjustment problem: every keyframe of the graph, every flow edge, one gauge.

One flow factor per source keyframe with all of its out-edges (fgslam/graph/problem.py). Flow only, no mono
prior: the global BA corrects poses and depths from multi-view geometry; the frontend's DSPO stage
refits each keyframe's prior scale/shift when the keyframe is next in its window. The gauge (keyframe 0's
pose and a scale range while every keyframe moves, the held neighbours in a local BA) is the graph's
(fgslam/graph/gauge.py), and the problem is solved by the graph's LM (`solve_lm`) or by iSAM2
(fgslam/backend/incremental.py).

Graph plug-ins (fgslam/plugins) add their depth terms inside the flow factors and their pose factors on
the problem's poses.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors import DenseFlowFactor, DepthTerms
from fgslam.geometry import matrix_to_pose3
from fgslam.graph import Edge, KeyframeGraph, pose_key
from fgslam.graph.gauge import Gauge, gauge_factors, held_neighbours, local_gauge
from fgslam.graph.problem import flow_factor
from fgslam.plugins import PluginSet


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
            factor = flow_factor(graph, kf.id, edges, robust, depth_terms=terms)
        factors[kf.id], signatures[kf.id] = factor, signature
    plugin_graph = gtsam.NonlinearFactorGraph()
    for factor in plugins.pose_factors(graph, involved):
        plugin_graph.add(factor)
    return GlobalProblem(factors, signatures, gauge_graph, values, plugin_graph)

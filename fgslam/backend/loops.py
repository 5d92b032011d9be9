"""Loop closure by geometry (GlORIE-SLAM's idea): the current poses and depths already say which old
keyframes a recent one sees again; the flow of such a pair is then estimated from the flow that the
geometry predicts, which is what makes a long-range edge measurable at all (DESIGN, Tracking).

Three gates keep a wrong loop out: the geometric candidate test (small predicted flow), an appearance
check (the flow method's own confidence: forward-backward consistency and photometric agreement, low
when the two views show different places) and, after optimisation, the residual test
(`reprojection_inliers`): a true loop edge agrees with the optimised geometry, a wrong one cannot.
"""
from __future__ import annotations

import numpy as np

from fgslam.graph import Edge, KeyframeGraph
from fgslam.graph.grid import predict_targets


def loop_candidates(graph: KeyframeGraph, sources, min_gap: int, max_flow: float, nms: int, max_loops: int,
                    exclude=frozenset()) -> list[tuple[int, int]]:
    """(recent i, old j) pairs, j < i - min_gap, whose predicted mean grid flow (worse direction) is below
    `max_flow`, best first, after non-maximum suppression in (i, j): an accepted pair suppresses every
    pair within `nms` ids on both axes, so the loops spread over the revisit. Pairs already joined by an
    edge, or in `exclude` (rejected before), are skipped; each source tests its nearest views only
    (`KeyframeGraph.nearest_views`), so the search costs the same however many keyframes there are."""
    scored = []
    for i in sorted(set(sources)):
        for j in graph.nearest_views(i, range(0, i - min_gap)):
            if (i, j) in graph.edges or (j, i) in graph.edges or (i, j) in exclude:
                continue
            flow = max(graph.predicted_flow(i, j), graph.predicted_flow(j, i))
            if flow < max_flow:
                scored.append((flow, i, j))
    chosen: list[tuple[int, int]] = []
    for _, i, j in sorted(scored):
        if len(chosen) >= max_loops:
            break
        if all(abs(i - a) > nms or abs(j - b) > nms for a, b in chosen):
            chosen.append((i, j))
    return chosen


def reprojection_inliers(graph: KeyframeGraph, edge: Edge, inlier_px: float) -> float:
    """Fraction of the edge's observed pixels (weight > 0) whose target lies within `inlier_px` grid
    pixels of where the current geometry projects them; 0 when nothing is observed."""
    a, b = graph.keyframes[edge.i], graph.keyframes[edge.j]
    predicted, valid = predict_targets(a.pose, b.pose, a.disparity, graph.intrinsics)
    observed = edge.weight > 0
    if not observed.any():
        return 0.0
    error = np.linalg.norm(edge.target - predicted, axis=-1)
    return float((observed & valid & (error < inlier_px)).sum() / observed.sum())

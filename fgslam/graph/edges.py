"""Flow edges measured from the graph's current geometry: what the frontend's edges and the backend's loop
edges are made of, so that both mean the same."""
from __future__ import annotations

import numpy as np

from fgslam.graph.grid import pool_flow, predict_targets, targets_to_image_flow
from fgslam.graph.keyframe_graph import Edge, KeyframeGraph


def measure_edge(graph: KeyframeGraph, flow, i: int, j: int, border: int = 0) -> Edge:
    """Flow edge (i, j) from the flow method seeded with the flow the current geometry predicts: the
    tracker's edges and the backend's loop edges alike, so that both mean the same. Pass the tracker's
    `border` (`tracking.flow_border`), else the flow that DIS shortens near the image border
    (`border_mask`) enters with full weight."""
    a, b = graph.keyframes[i], graph.keyframes[j]
    result = flow(a.image, b.image, init_flow=_predicted_flow(graph, i, j))
    return _pooled_edge(graph, i, j, result, border)


def measure_edges(graph: KeyframeGraph, flow, pairs, border: int = 0) -> list[Edge]:
    """`measure_edge` for every pair; a pair wanted in both directions is measured once as a pair
    (`FlowEstimator.pair`), each direction the other's consistency check: half the flow estimates."""
    wanted = dict.fromkeys(pairs)          # in order, without repeats
    done: dict[tuple[int, int], Edge] = {}
    for i, j in wanted:
        if (i, j) in done:
            continue
        if (j, i) in wanted and i != j:
            a, b = graph.keyframes[i], graph.keyframes[j]
            forward, backward = flow.pair(a.image, b.image, _predicted_flow(graph, i, j), _predicted_flow(graph, j, i))
            done[(i, j)] = _pooled_edge(graph, i, j, forward, border)
            done[(j, i)] = _pooled_edge(graph, j, i, backward, border)
        else:
            done[(i, j)] = measure_edge(graph, flow, i, j, border)
    return [done[pair] for pair in wanted]


def _stride(graph: KeyframeGraph, i: int) -> int:
    kf = graph.keyframes[i]
    return kf.pixels.shape[0] // kf.disparity.shape[0]


def _predicted_flow(graph: KeyframeGraph, i: int, j: int) -> np.ndarray:
    """The image-resolution flow i -> j the current poses and i's depths predict (a flow method's seed)."""
    a, b = graph.keyframes[i], graph.keyframes[j]
    predicted, _ = predict_targets(a.pose, b.pose, a.disparity, graph.intrinsics)
    return targets_to_image_flow(predicted, _stride(graph, i), (a.pixels.shape[1], a.pixels.shape[0]))


def _pooled_edge(graph: KeyframeGraph, i: int, j: int, result, border: int) -> Edge:
    target, weight = pool_flow(result.flow, result.confidence, _stride(graph, i), border)
    return Edge(i, j, target, weight)

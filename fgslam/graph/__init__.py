"""The keyframe graph: the state the tracking frontend, the backend, the fusion and the graph plug-ins share.

Keyframes (their geometry written only through the graph, each change counted in a revision), flow edges
and how they are measured, the GTSAM keys of its variables, the gauge, and what every problem over it
shares (flow factors from its edges, the LM solve, the update checks). It imports neither
`fgslam.tracking` nor `fgslam.backend`: both are built on it.
"""
from fgslam.graph.edges import measure_edge, measure_edges
from fgslam.graph.keyframe_graph import Edge, GraphState, Keyframe, KeyframeGraph
from fgslam.graph.keys import pose_key, scale_key

__all__ = ["Edge", "GraphState", "Keyframe", "KeyframeGraph", "measure_edge", "measure_edges", "pose_key",
           "scale_key"]

"""What a backend run changed, in the form the mapper (deformation) and the fusion consume."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgslam.graph import GraphState, KeyframeGraph


@dataclass
class BackendUpdate:
    """Per-keyframe changes of one backend run (only keyframes that changed appear).

    `poses`: kf id -> new T_wc. `depth_ratios`: kf id -> new depth / old depth (median over the grid),
    the scalar `Mapper.update_keyframes` rescales that keyframe's Gaussians by. `disparities`: kf id ->
    the new (h, w) grid inverse depth, from which the fusion recomputes the proxy depth. `loops`: the
    loop pairs (i, j) this run added and kept.
    """
    kind: str                                         # "loop" | "global_ba" | "final"
    poses: dict[int, np.ndarray] = field(default_factory=dict)
    depth_ratios: dict[int, float] = field(default_factory=dict)
    disparities: dict[int, np.ndarray] = field(default_factory=dict)
    loops: list[tuple[int, int]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def keyframes(self) -> list[int]:
        return sorted(set(self.poses) | set(self.disparities))


def diff_update(kind: str, before: GraphState, graph: KeyframeGraph, loops, seconds: float) -> BackendUpdate:
    """The update that takes `before` to the graph's current state: the keyframes written since (their
    revisions) whose pose or inverse depths differ from `before`'s."""
    update = BackendUpdate(kind, loops=list(loops), seconds=seconds)
    for k in graph.changed(dict(enumerate(before.revisions))):
        kf, pose, disparity = graph.keyframes[k], before.poses[k], before.disparities[k]
        pose_changed = not np.allclose(kf.pose, pose, rtol=0.0, atol=1e-12)
        depth_changed = not np.allclose(kf.disparity, disparity, rtol=1e-12, atol=0.0)
        if pose_changed or depth_changed:
            update.poses[kf.id] = kf.pose.copy()
            update.disparities[kf.id] = kf.disparity.copy()
            update.depth_ratios[kf.id] = float(np.median(disparity / kf.disparity))
    return update

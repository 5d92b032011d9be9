"""What a backend run changed: the keyframes it moved and the loops it kept, for the session's log and a
`Session(on_backend=...)` observer (the map follows the graph's revisions itself: fgslam/session/map_follower.py)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fgslam.graph import GraphState, KeyframeGraph


@dataclass
class BackendUpdate:
    """One backend run: `poses` (kf id -> new T_wc) of the keyframes whose pose or inverse depths it changed,
    `loops` the loop pairs (i, j) it added and kept."""
    kind: str                                         # "loop" | "global_ba" | "final"
    poses: dict[int, np.ndarray] = field(default_factory=dict)
    loops: list[tuple[int, int]] = field(default_factory=list)


def diff_update(kind: str, before: GraphState, graph: KeyframeGraph, loops) -> BackendUpdate:
    """The update that takes `before` to the graph's current state: the keyframes written since (their
    revisions) whose pose or inverse depths differ from `before`'s."""
    update = BackendUpdate(kind, loops=list(loops))
    for k in graph.changed(dict(enumerate(before.revisions))):
        kf, pose, disparity = graph.keyframes[k], before.poses[k], before.disparities[k]
        pose_changed = not np.allclose(kf.pose, pose, rtol=0.0, atol=1e-12)
        depth_changed = not np.allclose(kf.disparity, disparity, rtol=1e-12, atol=0.0)
        if pose_changed or depth_changed:
            update.poses[kf.id] = kf.pose.copy()
    return update

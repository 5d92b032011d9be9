"""The gauge of a keyframe graph's problems: what holds the rigid motion and the scale that a monocular flow
problem leaves free.

Global (every keyframe moves): keyframe 0's pose is held by a tight prior and the scale by a tight range
factor holding the distance of keyframe 0 to an anchor keyframe (the first one at least half a median
keyframe step away, so the distance is well measured) at its value after normalisation. Both are ordinary
factors, so the same problem runs in LM and iSAM2 (whose linear systems must be fully determined). A graph
plug-in that fixes the scale replaces the range factor; one that fixes positions replaces the translation of
the pose-0 prior, whose rotation stays the gauge's (the world was mapped into the plug-in's frame when the
scale was fixed: PluginSet.fix_gauge).

Local (a window of keyframes moves): the keyframes outside it that share an edge with it are held by tight
pose priors; two or more of them, apart, fix pose and scale.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from fgslam.geometry import matrix_to_pose3
from fgslam.graph.keyframe_graph import KeyframeGraph
from fgslam.graph.keys import pose_key

GAUGE_SIGMA = 1e-4          # of the pose-0 prior (rad, translation units) and of the scale range
FREE_SIGMA = 1e4            # of a gauge direction a plug-in holds instead


@dataclass(frozen=True)
class Gauge:
    anchor: int             # keyframe whose distance to keyframe 0 fixes the scale
    distance: float
    pose0: np.ndarray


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

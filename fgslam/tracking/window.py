"""DSPO on a window of the keyframe graph with GTSAM Levenberg-Marquardt.

One DenseFlowFactor per source keyframe in the window (variable projection: the factor owns and
solves that keyframe's inverse depths, GTSAM sees poses and scale/shift only), with the graph plug-ins'
depth terms inside it and their pose factors on the window's free poses (fgslam/plugins). Stages:
  "poses"  - stage 1 (DBA): poses + depths from flow alone;
  "scales" - stage 2: depths + mono scale/shift, every pose held;
  "joint"  - poses + depths + scale/shift with the mono prior in one problem;
  "depths" - depths from flow alone, every pose held (poses given: `tracking.source` gt | file).
The flow factors, the LM solve and the update checks are the graph's (fgslam/graph/problem.py): an update
that diverges is rejected, the graph keeps its previous state and the caller counts the event.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors import DenseFlowFactor, MonoPrior
from fgslam.geometry import matrix_to_pose3
from fgslam.graph import KeyframeGraph, pose_key, scale_key
from fgslam.graph.problem import UpdateChecks, flow_factor, solve_lm
from fgslam.plugins import PluginSet

STAGES = ("poses", "scales", "joint", "depths")


@dataclass
class WindowSettings:
    alpha1: float
    alpha2: float
    robust: float                 # Huber threshold of the flow residual (grid pixels)
    min_valid_fraction: float
    max_cost_ratio: float


@dataclass
class StageReport:
    accepted: bool
    reason: str
    cost_before: float
    cost_after: float
    informative: int = 0          # pixels with depth information after the stage (a cost over fewer pixels is lower)


@dataclass
class WindowProblem:
    factors: dict[int, DenseFlowFactor]     # source keyframe -> its flow factor
    values: gtsam.Values                    # the free poses (and scale/shift variables)
    graph: gtsam.NonlinearFactorGraph       # every factor of the problem, plug-ins' included
    anchored: set[int]                      # keyframes whose pose and depths the stage holds


class WindowOptimizer:
    def __init__(self, settings: WindowSettings, plugins: PluginSet | None = None):
        self.settings = settings
        self.plugins = plugins if plugins is not None else PluginSet()
        self.checks = UpdateChecks(settings.max_cost_ratio, settings.min_valid_fraction)

    def optimize(self, graph: KeyframeGraph, window: list[int], fixed: set[int], stage: str, iterations: int,
                 low_error: dict[int, np.ndarray] | None = None, depth_anchor: float = 0.0,
                 depth_damping: float = 0.0) -> StageReport:
        """Run `iterations` of LM for one stage on keyframes `window` (ids), holding the poses of `fixed`
        and of everything outside.

        `low_error` maps a keyframe id to its multi-view consistent pixels (strong mono prior there).
        `depth_anchor` > 0 holds the depths of held sources of edges into free poses with a prior of
        that weight (0 during warm-up, when no depth is estimated yet). `depth_damping` > 0 puts a prior
        of that weight at the depths each other source enters the stage with (where it has no mono prior):
        where the parallax is too small to measure a translation, the flow alone lets the translations and
        the inverse depths shrink together towards the pure-rotation solution, and the scale collapses.
        """
        if stage not in STAGES:
            raise ValueError(f"window stage must be one of {STAGES}, got {stage!r}")
        if stage == "depths":
            return self._solve_depths(graph, window, depth_anchor)
        problem = self.problem(graph, window, fixed, stage, low_error, depth_anchor, depth_damping)
        if not problem.factors:
            return StageReport(False, "no edges", 0.0, 0.0)
        factors = problem.factors
        solution = solve_lm(problem.graph, problem.values, iterations)
        cost_before, cost_after = solution.cost_before, solution.cost_after
        reason = self.checks.reason(factors, cost_before, cost_after)
        informative = sum(int((np.asarray(f.information) > 0).sum()) for f in factors.values())
        if reason:
            return StageReport(False, reason, cost_before, cost_after, informative)
        held = problem.anchored           # their poses and depths stay as they were
        graph.write_back(solution.values, factors, [i for i in factors if i not in held])
        return StageReport(True, "", cost_before, cost_after, informative)

    def problem(self, graph: KeyframeGraph, window: list[int], fixed: set[int], stage: str,
                low_error: dict[int, np.ndarray] | None = None, depth_anchor: float = 0.0,
                depth_damping: float = 0.0) -> WindowProblem:
        """The LM problem of one stage ("poses", "scales" or "joint"; arguments as `optimize`): the flow
        factors, with the plug-ins' depth terms inside, and the plug-ins' factors on the free poses."""
        use_prior = stage in ("scales", "joint")
        free_poses = [] if stage == "scales" else [i for i in window if i not in fixed]
        anchored = self._anchored(graph, set(free_poses)) if free_poses and depth_anchor > 0 else set()
        factors, values = self._build(graph, sorted(set(window) | anchored), set(free_poses), use_prior,
                                      low_error or {}, anchored, depth_anchor, depth_damping)
        nonlinear = gtsam.NonlinearFactorGraph()
        for f in factors.values():
            nonlinear.add(f.factor)
        if factors:
            for factor in self.plugins.pose_factors(graph, free_poses):
                nonlinear.add(factor)
        return WindowProblem(factors, values, nonlinear, anchored)

    def _solve_depths(self, graph: KeyframeGraph, window: list[int], depth_anchor: float = 0.0) -> StageReport:
        """Inverse depths of `window` for the poses as they are, without LM.

        With every pose held, each pixel's depth is an independent 1-D problem that the factor's own
        per-pixel solve finishes (and a factor with every pose fixed would have no GTSAM variable), so
        the factors are built with the poses as values and asked for their depths directly. Keyframes
        are independent here, so each one's solve is kept or rejected on its own: one badly observed
        keyframe (a blurred frame) does not freeze the window's other depths. The report is rejected,
        with the first reason, when any keyframe was; its costs are both the solved cost (no LM step).
        `depth_anchor` > 0 adds a prior of that weight at each keyframe's current depths, so pixels
        with too little parallax keep them instead of running off to infinity.
        """
        involved = set(window) | {e.j for i in window for e in graph.out_edges(i)}
        anchored = set(window) if depth_anchor > 0 else set()
        factors, values = self._build(graph, window, involved, False, {}, anchored, depth_anchor)
        if not factors:
            return StageReport(False, "no edges", 0.0, 0.0)
        cost, reasons = 0.0, []
        for i, f in factors.items():
            cost += f.cost(values)            # solves the keyframe's depths
            reason = self.checks.depth_problem(i, f)
            if reason:
                reasons.append(reason)
            else:
                graph.write(i, disparity=f.disparity)
        return StageReport(not reasons, reasons[0] if reasons else "", cost, cost)

    @staticmethod
    def _anchored(graph, free_poses) -> set[int]:
        """Keyframes whose depths are held: held sources (in the window or older) of edges into free poses."""
        return {i for (i, j) in graph.edges if j in free_poses and i not in free_poses}

    @staticmethod
    def _anchor_prior(kf, weight: float) -> MonoPrior:
        """A constant prior at the keyframe's current inverse depth (MonoPrior with fixed theta=1, gamma=0)."""
        everywhere = np.ones(kf.disparity.shape, dtype=bool)
        return MonoPrior(None, 1.0 / kf.disparity, everywhere, alpha1=0.0, alpha2=weight)

    def _build(self, graph, window, free_poses, use_prior, low_error, anchored, depth_anchor, depth_damping=0.0):
        s = self.settings
        values = gtsam.Values()
        for i in free_poses:
            values.insert(pose_key(i), matrix_to_pose3(graph.keyframes[i].pose))
        factors = {}
        for i in window:
            edges = graph.out_edges(i)
            if i in anchored:   # a held source constrains only the free poses it points to
                edges = [e for e in edges if e.j in free_poses]
            if not edges:
                continue
            kf = graph.keyframes[i]
            involved = {i} | {e.j for e in edges}
            fixed_poses = {pose_key(k): matrix_to_pose3(graph.keyframes[k].pose)
                           for k in involved if k not in free_poses}
            prior = None
            if i in anchored:
                prior = self._anchor_prior(kf, depth_anchor)
            elif use_prior and kf.mono is not None and kf.scale_shift is not None:
                mask = low_error.get(i, np.zeros(kf.disparity.shape, dtype=bool))
                prior = MonoPrior(scale_key(i), kf.mono, mask, alpha1=s.alpha1, alpha2=s.alpha2,
                                  theta_gamma=tuple(kf.scale_shift))
                values.insert(scale_key(i), np.asarray(kf.scale_shift, dtype=np.float64))
            elif depth_damping > 0:
                prior = self._anchor_prior(kf, depth_damping)
            if not involved & free_poses and (prior is None or prior.scale_key is None):
                continue    # every pose it sees is held (tracking.radius 1, held keyframes): a constant here
            factors[i] = flow_factor(graph, i, edges, s.robust, prior=prior, fixed_poses=fixed_poses,
                                     depth_terms=self.plugins.depth_terms(graph, i))
        return factors, values

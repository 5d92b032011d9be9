"""iSAM2 over the global problem, for the cheap update after a loop edge is added.

The solver keeps one factor per source keyframe. On each update, factors whose out-edges changed
(new loop or temporal edges, re-estimated flow) are removed and re-added, new keyframes' poses are
inserted, and iSAM2 relinearises only what moved (the dense factors are GTSAM factors like any other,
so its fluid relinearisation applies). Its linearisation points are its own: after a scheduled LM
global BA (which renormalises the scale) the solver is reset and the next update starts from a batch.
The graph plug-ins' pose factors are few and cheap: each update replaces all of them with the problem's.
"""
from __future__ import annotations

import gtsam

from fgslam.backend.problem import GlobalProblem


class IncrementalSolver:
    def __init__(self, relinearize_threshold: float = 1e-3):
        self.relinearize_threshold = relinearize_threshold
        self.reset()

    def reset(self) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._slots: dict[int, tuple[int, bytes]] = {}    # source keyframe -> (factor index, signature)
        self._plugin_slots: list[int] = []               # factor indices of the plug-ins' pose factors
        self.factors: dict = {}                          # source keyframe -> active DenseFlowFactor
        self.started = False

    def active(self) -> dict[int, tuple[bytes, object]]:
        """Source keyframe -> (signature, factor) of the factors the solver holds (`build_problem(reuse=)`)."""
        return {kf: (slot[1], self.factors[kf]) for kf, slot in self._slots.items()}

    def update(self, problem: GlobalProblem, extra_iterations: int) -> gtsam.Values:
        """Bring the solver's factors in line with `problem` and return the new estimate.
        The first call after a reset adds everything (with the problem's gauge) as one batch."""
        new_factors, removed, sources = gtsam.NonlinearFactorGraph(), list(self._plugin_slots), []
        if not self.started:
            new_factors.push_back(problem.gauge_graph)
        gauge_count = new_factors.size()
        new_factors.push_back(problem.plugin_graph)
        plugin_count = problem.plugin_graph.size()
        for kf, factor in problem.factors.items():
            slot = self._slots.get(kf)
            if slot is not None and slot[1] == problem.signatures[kf]:
                continue
            if slot is not None:
                removed.append(slot[0])
            new_factors.add(factor.factor)
            sources.append(kf)
        new_values = gtsam.Values()
        estimate_keys = set(self._isam.getLinearizationPoint().keys()) if self.started else set()
        for key in problem.values.keys():
            if key not in estimate_keys:
                new_values.insert(key, problem.values.atPose3(key))
        result = self._isam.update(new_factors, new_values, removed)
        indices = list(result.getNewFactorsIndices())[gauge_count:]
        self._plugin_slots = indices[:plugin_count]
        for kf, index in zip(sources, indices[plugin_count:]):
            self._slots[kf] = (index, problem.signatures[kf])
            self.factors[kf] = problem.factors[kf]
        self.started = True
        for _ in range(extra_iterations):
            self._isam.update()
        return self._isam.calculateEstimate()

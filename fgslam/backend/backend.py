"""The backend the pipeline calls: loop closure + global BA on a schedule, emitting map updates.

    backend = Backend(graph, flow, settings, plugins, lock, border)  # the tracker's graph, its flow method,
                                                      # graph plug-ins, the lock the graph's readers take, and
                                                      # its tracking.flow_border (loop edges measured alike)
    update = backend.maybe_run(num_keyframes)         # after each new keyframe; None when nothing ran
    final = backend.finish()                          # final global BA over every keyframe, loop edges re-measured
    backend.metrics()                                 # counters + settings for metrics.json

Per call: loop candidates among the newest `loop_recent` keyframes are measured and added as edges
(appearance-checked); every `every` keyframes an LM BA runs, and between those a loop is absorbed by
a BA too, unless the current geometry already passes its residual test (then the loop's edges wait for
the next scheduled BA; the frontend holds its window to them meanwhile). While streaming a BA is local:
the newest `window` keyframes move and the keyframes they share an edge with are held, so a run costs
the same at keyframe 50 and at keyframe 5,000 (with `window: 0` it is a normalised global BA every time
and a loop goes to iSAM2, or LM with `incremental: false`: the cost per keyframe then grows with the
graph). After the optimisation each new loop edge must pass the residual test: failing edges are removed, the previous
estimate is restored and the optimisation re-runs once with the survivors.

An LM BA that lowers the cost by less than `min_gain` of it is not applied. Without a loop the BA's edges are the
ones the frontend has already solved window by window, and what is left to move is what they barely determine:
on a forward drive (the KITTI snippet, no loop) each BA bought 0.01-0.05% of the cost by bending the scale along
the path, and together they took ATE from 12.6 to 32 cm; on TUM fr1/rpy the BAs that absorb loops buy 0.25-36%
(docs/RESULTS.md, "A backend that keeps what the frontend had"). The result is written into
the tracker's graph (tracking continues from it) and returned as a `BackendUpdate`. Every write of poses
and depths (a result, a rescaling, an undo) happens whole under `lock`, so that another thread reading
the graph under it (the mapping thread) never sees half of one, while the optimisation itself runs
unlocked (the pipeline overlaps the final BA with the mapping queue).

A loop edge is measured when the loop is found, with its flow initialised from the drifted geometry;
the final global BA is therefore re-run `final_loop_rounds` times, each after re-measuring every loop
edge from the corrected geometry (the frontend's refine rounds, for the loop edges).
"""
from __future__ import annotations

import time
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict, dataclass

from fgslam.backend.incremental import IncrementalSolver
from fgslam.backend.loops import loop_candidates, reprojection_inliers
from fgslam.backend.problem import build_problem, check_solution, choose_gauge, solve_lm, write_back
from fgslam.backend.settings import BackendSettings
from fgslam.backend.update import BackendUpdate, GraphState, diff_update
from fgslam.plugins import PluginSet
from fgslam.tracking.graph import KeyframeGraph, measure_edges


@dataclass
class BackendCounters:
    loops_detected: int = 0          # geometric candidates measured
    loops_accepted: int = 0          # kept after the residual test
    loops_rejected: int = 0          # failed the appearance check or the residual test
    ba_runs: int = 0                 # LM global BAs (scheduled + final)
    isam_updates: int = 0
    lm_iterations: int = 0
    rejected_updates: int = 0        # optimisations discarded by the sanity check
    insignificant_updates: int = 0   # LM BAs not applied: they lowered the cost by less than `min_gain`
    loop_rounds: int = 0             # final BA rounds run on re-measured loop edges and kept
    seconds: float = 0.0


class Backend:
    def __init__(self, graph: KeyframeGraph, flow, settings: BackendSettings, plugins: PluginSet | None = None,
                 lock: AbstractContextManager | None = None, border: int = 0):
        """`border`: the tracker's `tracking.flow_border`, so that loop edges are measured as its edges are."""
        self.graph, self.flow, self.s, self.border = graph, flow, settings, int(border)
        self.plugins = plugins if plugins is not None else PluginSet()
        self.lock = nullcontext() if lock is None else lock
        self.counters = BackendCounters()
        self.loop_pairs: list[tuple[int, int]] = []       # accepted (recent, old) pairs
        self._rejected_pairs: set[tuple[int, int]] = set()
        self._isam = IncrementalSolver()
        self._last_ba = 0
        self._gauge = None                 # iSAM2's gauge, chosen when it starts

    # ------------------------------------------------------------------------------------ public

    def maybe_run(self, num_keyframes: int | None = None) -> BackendUpdate | None:
        """Run what the schedule asks for at `num_keyframes` (default: the graph's count)."""
        n = len(self.graph.keyframes) if num_keyframes is None else int(num_keyframes)
        if n < 2:
            return None
        start, before = time.perf_counter(), GraphState.of(self.graph)
        loops = self._measure_loops(range(max(0, n - self.s.loop_recent), n)) if self.s.loop else []
        if self.s.global_ba and n - self._last_ba >= self.s.every:
            self._last_ba = n
            kept = self._optimise(loops, self._streaming_ba, self.s.iterations, scheduled=True)
            kind = "global_ba"
        elif loops and self.s.window and not self._failing_loops(loops):
            kept = self._accept(loops)     # the geometry agrees with them already: the next scheduled BA has them
            kind = "loop"
        elif loops:
            kept = self._optimise(loops, self._loop_solver(), self.s.iterations, scheduled=False)
            kind = "loop"
        else:
            return None
        return self._finish_update(kind, before, kept, start)

    def finish(self) -> BackendUpdate:
        """Final global BA over every keyframe (loops first, when enabled); an empty update if disabled."""
        start, before = time.perf_counter(), GraphState.of(self.graph)
        n = len(self.graph.keyframes)
        loops = self._measure_loops(range(max(0, n - self.s.loop_recent), n)) if self.s.loop and n >= 2 else []
        kept = []
        if self.s.global_ba and n >= 2:
            kept = self._optimise(loops, self._global_ba, self.s.final_iterations, scheduled=True)
            self._remeasured_loop_rounds(self.s.final_loop_rounds, self.s.final_iterations)
        elif loops:
            kept = self._optimise(loops, self._loop_solver(), self.s.iterations, scheduled=False)
        return self._finish_update("final", before, kept, start)

    def force_loop(self, i: int, j: int, edges=None) -> BackendUpdate:
        """Add the loop pair (i, j) whatever the geometry says, measured by the flow method or given as
        its two `edges` (i->j, j->i), then optimise as for a detected loop. For diagnostics and the
        wrong-loop test: the appearance check and the residual test must still keep a bad pair out."""
        start, before = time.perf_counter(), GraphState.of(self.graph)
        loops = self._measure_pairs([(i, j)], edges)
        kept = self._optimise(loops, self._loop_solver(), self.s.iterations, scheduled=False) if loops else []
        return self._finish_update("loop", before, kept, start)

    def metrics(self) -> dict:
        """Counters, accepted loop pairs and the settings used, for metrics.json."""
        return {**asdict(self.counters), "loop_pairs": [list(p) for p in self.loop_pairs],
                "settings": self.s.as_dict()}

    # -------------------------------------------------------------------------------------- loops

    def _measure_loops(self, sources) -> list[tuple[int, int]]:
        pairs = loop_candidates(self.graph, sources, self.s.loop_min_gap, self.s.loop_max_flow, self.s.loop_nms,
                                self.s.max_loops, exclude=self._rejected_pairs)
        return self._measure_pairs(pairs)

    def _measure_pairs(self, pairs, given_edges=None) -> list[tuple[int, int]]:
        """Flow edges both ways for each pair; pairs failing the appearance check are not added."""
        added = []
        for i, j in pairs:
            self.counters.loops_detected += 1
            edges = given_edges or measure_edges(self.graph, self.flow, ((i, j), (j, i)), self.border)
            if min(float(e.weight.mean()) for e in edges) < self.s.loop_min_confidence:
                self._reject(i, j)
                continue
            for e in edges:
                self.graph.set_edge(e)
            added.append((i, j))
        return added

    def _reject(self, i: int, j: int) -> None:
        self.counters.loops_rejected += 1
        self._rejected_pairs.add((i, j))
        self.graph.remove_edge(i, j)
        self.graph.remove_edge(j, i)

    def _failing_loops(self, loops) -> list[tuple[int, int]]:
        """Residual test on the optimised graph: both directions must have enough inliers."""
        return [(i, j) for i, j in loops
                if min(reprojection_inliers(self.graph, self.graph.edges[p], self.s.loop_inlier_px)
                       for p in ((i, j), (j, i))) < self.s.loop_min_inliers]

    def _remeasured_loop_rounds(self, rounds: int, iterations: int) -> None:
        """Up to `rounds` global BAs, each after re-measuring every accepted loop edge from the current
        geometry. A round whose BA is not sound or whose loop edges fail the residual test is undone
        (estimate and edges) and ends the rounds."""
        for _ in range(rounds):
            pairs = [(i, j) for i, j in self.loop_pairs if (i, j) in self.graph.edges and (j, i) in self.graph.edges]
            if not pairs:
                return
            keys = [p for i, j in pairs for p in ((i, j), (j, i))]
            state, edges = GraphState.of(self.graph), {p: self.graph.edges[p] for p in keys}
            for edge in measure_edges(self.graph, self.flow, keys, self.border):
                self.graph.set_edge(edge)
            if self._global_ba(iterations) and not self._failing_loops(pairs):
                self.counters.loop_rounds += 1
                continue
            self._restore(state)
            for edge in edges.values():
                self.graph.set_edge(edge)
            return

    # ------------------------------------------------------------------------------- optimisation

    def _optimise(self, loops, solve, iterations: int, scheduled: bool) -> list[tuple[int, int]]:
        """`solve` with the new `loops` in, then the residual test; returns the loops kept. Failing loops
        are removed, the previous estimate restored and `solve` re-run with the survivors (also with none
        when the run is `scheduled`: the global BA is due anyway)."""
        state = GraphState.of(self.graph)
        while True:
            if not solve(iterations):           # the solver left the graph as it was (in its gauge, see _lm_ba)
                for i, j in loops:
                    self._reject(i, j)
                return []
            failing = self._failing_loops(loops)
            if not failing:
                return self._accept(loops)
            self._restore(state)
            self._isam.reset()
            for i, j in failing:
                self._reject(i, j)
            loops = [p for p in loops if p not in failing]
            if not loops and not scheduled:
                return []

    def _accept(self, loops) -> list[tuple[int, int]]:
        self.counters.loops_accepted += len(loops)
        self.loop_pairs += loops
        return loops

    def _loop_solver(self):
        if self.s.window:
            return self._loop_ba
        return self._incremental if self.s.incremental else self._global_ba

    def _streaming_ba(self, iterations: int) -> bool:
        """The scheduled BA while streaming: local over the newest `window` keyframes (`_local_ba`)."""
        return self._local_ba(iterations, self.s.window)

    def _loop_ba(self, iterations: int) -> bool:
        """A loop found between scheduled BAs pulls the newest `loop_window` keyframes onto the old ones it
        sees again; the frontend holds its window to the loop edges from then on, and the next scheduled
        BA spreads the correction over `window` keyframes."""
        return self._local_ba(iterations, min(self.s.loop_window, self.s.window))

    def _local_ba(self, iterations: int, window: int) -> bool:
        """LM over the newest `window` keyframes, the keyframes they share an edge with held: its cost is
        the window's, whatever the length of the video. Over every keyframe while the graph is not
        longer than the window, or with `window: 0`."""
        n = len(self.graph.keyframes)
        if not window or n <= window:
            return self._global_ba(iterations)
        return self._lm_ba(iterations, active=range(n - window, n))

    def _global_ba(self, iterations: int) -> bool:
        """Normalised LM over every keyframe; False (graph untouched) if the result is not sound."""
        return self._lm_ba(iterations)

    def _lm_ba(self, iterations: int, active=None) -> bool:
        """LM over the `active` keyframes (default: all, after scale normalisation or the plug-ins' gauge,
        PluginSet.fix_gauge; a local BA keeps the scale its held keyframes have); False (the graph as it was,
        in its new gauge) if the result is not sound. A sound result that gains less than `min_gain` leaves the graph
        as the BA found it, not rescaled either (the frontend goes on as it would alone), unless a plug-in set the
        gauge."""
        entered = GraphState.of(self.graph)
        state = entered
        if active is None:
            with self.lock:
                self.plugins.fix_gauge(self.graph)  # kept when the BA is not: a plug-in's frame stays the world's
            state = GraphState.of(self.graph)
            problem = build_problem(self.graph, choose_gauge(self.graph), self.s.robust, plugins=self.plugins)
        else:
            active = set(active)
            problem = build_problem(self.graph, None, self.s.robust, active=active, plugins=self.plugins)
        result, cost_before, cost_after, done = solve_lm(problem, iterations)
        self.counters.ba_runs += 1
        self.counters.lm_iterations += done
        self._isam.reset()                 # its linearisation points belong to the old state
        if check_solution(problem.factors, cost_before, cost_after, self.s.max_cost_ratio,
                          self.s.min_valid_fraction):
            self.counters.rejected_updates += 1
            self._restore(state)
            return False
        if cost_before - cost_after < self.s.min_gain * cost_before:
            self.counters.insignificant_updates += 1     # sound, but nothing the graph did not know
            if not self.plugins:
                self._restore(entered)
            return True
        with self.lock:
            write_back(self.graph, problem.factors, result, active)
        return True

    def _incremental(self, _iterations: int) -> bool:
        """iSAM2 update with the graph's current factors; False (graph untouched) if it fails."""
        if not self._isam.started:
            with self.lock:
                self.plugins.fix_gauge(self.graph)
            self._gauge = choose_gauge(self.graph)
        problem = build_problem(self.graph, self._gauge, self.s.robust, reuse=self._isam.active(),
                                plugins=self.plugins)
        cost_before = problem.graph().error(problem.values)
        try:
            result = self._isam.update(problem, self.s.isam_iterations)
        except RuntimeError:                  # e.g. an indeterminate linear system
            self._isam.reset()
            self.counters.rejected_updates += 1
            return False
        self.counters.isam_updates += 1
        cost_after = problem.graph().error(result)
        if check_solution(problem.factors, cost_before, cost_after, self.s.max_cost_ratio,
                          self.s.min_valid_fraction):
            self._isam.reset()
            self.counters.rejected_updates += 1
            return False
        with self.lock:
            write_back(self.graph, problem.factors, result)
        return True

    def _restore(self, state: GraphState) -> None:
        with self.lock:
            state.restore(self.graph)

    def _finish_update(self, kind: str, before: GraphState, loops, start: float) -> BackendUpdate:
        seconds = time.perf_counter() - start
        self.counters.seconds += seconds
        return diff_update(kind, before, self.graph, loops, seconds)

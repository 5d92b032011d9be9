"""Global BA cost: the backend's problem (one variable-projection factor per keyframe, GTSAM LM) on a
synthetic graph of N keyframes at an HxW grid, timed per LM iteration.

The graph comes from `factors.synthetic.make_window` (true poses and depths, flow to the nearest
`--edges` keyframes with pixel noise); poses start perturbed, depths start at a flat guess. Rows: the
problem size, seconds to build it, seconds per LM iteration (each iterate() call: one linearisation of
every factor, i.e. a depth solve + Schur step per keyframe, plus GTSAM's sparse solve and a cost
evaluation per trial), the cost and the Sim(3)-aligned ATE before and after.

    .venv/bin/python -m bench.global_ba [--keyframes 100] [--grid 48 64] [--edges 4] [--iterations 5] [--json]
"""
from __future__ import annotations

import argparse
import json
import time

import gtsam
import numpy as np

from factors.synthetic import make_window, perturb_pose
from fgslam.backend.problem import build_problem
from fgslam.eval.trajectory import ate
from fgslam.graph import Edge, KeyframeGraph, pose_key
from fgslam.graph.gauge import choose_gauge


def synthetic_graph(keyframes: int, grid, edges: int, seed: int = 0):
    window = make_window(keyframes, edges, shape=tuple(grid), noise_px=0.3, seed=seed)
    rng = np.random.default_rng(seed)
    graph = KeyframeGraph(window.intrinsics)
    for k, pose in enumerate(window.poses):
        start = pose if k == 0 else perturb_pose(pose, 0.01, 0.5, rng)
        graph.add_keyframe(frame=k, timestamp=float(k), image=np.zeros((1, 1, 3), np.float32),
                           pose=start.matrix(), disparity=np.full(window.shape, 1.0 / 3.0))
    for i, out in window.edges.items():
        for e in out:
            graph.set_edge(Edge(i, e.j_key, e.target, e.weight[..., 0]))
    return graph, window


def pose_error(values: gtsam.Values, window) -> float:
    """ATE (Sim(3)-aligned: the monocular scale is a gauge) of the estimate against the true poses."""
    stamps = np.arange(len(window.poses), dtype=np.float64)
    estimate = np.stack([values.atPose3(pose_key(k)).matrix() for k in range(len(window.poses))])
    return ate((stamps, estimate), (stamps, np.stack([p.matrix() for p in window.poses])))["ate_rmse_m"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keyframes", type=int, default=100)
    parser.add_argument("--grid", type=int, nargs=2, default=[48, 64], metavar=("H", "W"))
    parser.add_argument("--edges", type=int, default=4, help="out-edges per keyframe")
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    graph, window = synthetic_graph(args.keyframes, args.grid, args.edges)
    start = time.perf_counter()
    problem = build_problem(graph, choose_gauge(graph), robust=0.5)
    nonlinear = problem.graph()
    build_s = time.perf_counter() - start
    cost_before, error_before = nonlinear.error(problem.values), pose_error(problem.values, window)
    optimizer = gtsam.LevenbergMarquardtOptimizer(nonlinear, problem.values, gtsam.LevenbergMarquardtParams())
    times = []
    for _ in range(args.iterations):
        start = time.perf_counter()
        optimizer.iterate()
        times.append(time.perf_counter() - start)
    result = optimizer.values()
    row = dict(keyframes=args.keyframes, grid=f"{args.grid[0]}x{args.grid[1]}", edges=len(graph.edges),
               factors=len(problem.factors), build_s=round(build_s, 3),
               s_per_iteration=round(float(np.mean(times)), 3), first_iteration_s=round(times[0], 3),
               cost_before=round(cost_before, 1), cost_after=round(nonlinear.error(result), 1),
               ate_before=round(error_before, 5), ate_after=round(pose_error(result, window), 5))
    width = max(len(k) for k in row)
    for key, value in row.items():
        print(f"{key:<{width}}  {value}")
    if args.json:
        print(json.dumps(row))


if __name__ == "__main__":
    main()

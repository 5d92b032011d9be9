"""Dense flow factor timings: smart (variable projection) vs explicit (depth chunks) formulation.

Windows of 8 keyframes x 4 out-edges, 25 x 3 and 50 x 3 at a 48x64 grid (synthetic, 0.3 px flow noise).
`smart_linearize_s`: one graph linearisation at new pose values (depth re-solve from the warm start +
Schur step, all factors); `explicit_linearize_s`: the explicit graph's linearisation at the same point;
`smart_lm_iter_s`: one GTSAM LM iteration on the smart graph (linearise, solve, trial error evaluations).
Each also has a `*_cpu_s` twin (process CPU time): on a shared machine wall time includes waiting for a
core, CPU time is what the work costs. Medians over `--repeats`.

Usage: .venv/bin/python -m bench.dense_flow_factor [--json] [--repeats N]
"""
from __future__ import annotations

import argparse
import json
import time

import gtsam
import numpy as np

from factors.synthetic import gauge_factors, make_window, perturb_pose, window_graph

CASES = [(8, 4), (25, 3), (50, 3)]
SHAPE = (48, 64)


def start_point(window, rng):
    values = gtsam.Values()
    for k, pose in enumerate(window.poses):
        values.insert(k, pose if k == 0 else perturb_pose(pose, 0.01, 0.5, rng))
    return values, [d * rng.uniform(0.9, 1.1, d.shape) for d in window.disparities]


def nearby(values, count, rng):
    """The poses moved by a small random step, as an LM step would (forces fresh depth solves)."""
    moved = gtsam.Values()
    for k in range(count):
        moved.insert(k, values.atPose3(k).retract(rng.normal(scale=1e-3, size=6)))
    return moved


def timed(function, repeats):
    """Median (wall, cpu) seconds of `function()`."""
    times = []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        function()
        times.append((time.perf_counter() - wall, time.process_time() - cpu))
    wall, cpu = np.median(np.array(times), axis=0)
    return float(wall), float(cpu)


def run_case(num_keyframes, out_edges, repeats, rng):
    window = make_window(num_keyframes, out_edges, SHAPE, noise_px=0.3, spacing=0.1, seed=0)
    values, disparities = start_point(window, rng)
    smart, _, _ = window_graph(window, disparities, "smart")
    smart.push_back(gauge_factors(window))
    smart.linearize(values)                                    # first solve from the initial depths
    points = [nearby(values, num_keyframes, rng) for _ in range(repeats)]
    smart_linearize = timed(lambda: smart.linearize(points.pop()), repeats)

    explicit, depth_values, _ = window_graph(window, disparities, "explicit")
    explicit.push_back(gauge_factors(window))
    explicit_values = gtsam.Values(values)
    explicit_values.insert(depth_values)
    explicit_linearize = timed(lambda: explicit.linearize(explicit_values), max(1, repeats // 2))

    optimizer = gtsam.LevenbergMarquardtOptimizer(smart, values, gtsam.LevenbergMarquardtParams())
    smart_lm_iter = timed(optimizer.iterate, 3)
    return {"keyframes": num_keyframes, "out_edges": out_edges, "edges": num_keyframes * out_edges,
            "smart_linearize_s": smart_linearize[0], "explicit_linearize_s": explicit_linearize[0],
            "smart_lm_iter_s": smart_lm_iter[0], "smart_linearize_cpu_s": smart_linearize[1],
            "explicit_linearize_cpu_s": explicit_linearize[1], "smart_lm_iter_cpu_s": smart_lm_iter[1]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print a JSON object as the last line")
    parser.add_argument("--repeats", type=int, default=5, help="timed linearisations per case")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cases = [run_case(k, e, args.repeats, rng) for k, e in CASES]
    print("milliseconds, wall (cpu)")
    print(f"{'window':>8} {'edges':>6} {'smart linearise':>18} {'explicit linearise':>20} {'speed-up':>9} "
          f"{'smart LM iteration':>20}")
    for c in cases:
        print(f"{c['keyframes']:>4} x {c['out_edges']:<1} {c['edges']:>6} "
              f"{1e3 * c['smart_linearize_s']:>9.1f} ({1e3 * c['smart_linearize_cpu_s']:>6.1f}) "
              f"{1e3 * c['explicit_linearize_s']:>10.1f} ({1e3 * c['explicit_linearize_cpu_s']:>7.1f}) "
              f"{c['explicit_linearize_s'] / c['smart_linearize_s']:>8.1f}x "
              f"{1e3 * c['smart_lm_iter_s']:>11.1f} ({1e3 * c['smart_lm_iter_cpu_s']:>6.1f})")
    if args.json:
        print(json.dumps({"cases": cases}))


if __name__ == "__main__":
    main()

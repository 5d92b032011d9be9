"""Closing-refinement schedules compared on one map: coarse (1/downsample) steps, then full-resolution ones.

Replays the keyframes of a `fgslam run` directory into one mapper (final poses, saved proxy depths, as
`bench/mapper.py --run` does), then runs each schedule from a copy of that same map and prints its wall and
CPU seconds and the keyframe / held-out PSNR. A schedule is `COARSE:FULL` steps (`mapping.final_iters` is
their sum, `mapping.final_full_resolution` the full share).

    .venv/bin/python -m bench.refinement --run runs/tum-full [--keyframes 30] [--schedules 0:200 150:50 300:50]
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time
from pathlib import Path

import torch

from bench.mapper import evaluate, run_views, to_torch
from fgslam.rundir import RunDir
from mapping.mapper import Mapper


def refine(mapper: Mapper, coarse: int, full: int) -> None:
    """`Mapper.finalize` with `coarse + full` steps, `full` of them at full resolution."""
    mapper.config = dataclasses.replace(mapper.config, final_full_resolution=full / (coarse + full))
    mapper.finalize(coarse + full)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a run directory of `fgslam run`")
    parser.add_argument("--keyframes", type=int, default=None, help="replay only the first N keyframes")
    parser.add_argument("--schedules", nargs="+", default=["0:200", "150:50", "300:50"], metavar="COARSE:FULL")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    schedules = [tuple(int(n) for n in s.split(":")) for s in args.schedules]

    views = run_views(args.run)
    views.keyframes = views.keyframes[:args.keyframes]
    views.held_out = [(i, pose) for i, pose in views.held_out if i < views.keyframes[-1][0]]
    ds, camera = views.dataset, views.dataset.camera
    mapper = Mapper(RunDir(args.run).read_config()["mapping"], seed=0)
    start = time.perf_counter()
    for kf_id, (i, pose, depth) in enumerate(views.keyframes):
        mapper.add_keyframe(kf_id, to_torch(ds[i].image), torch.from_numpy(depth), pose, camera.intrinsics)
        mapper.optimize()
    print(f"{len(views.keyframes)} keyframes mapped in {time.perf_counter() - start:.1f} s, "
          f"{mapper.num_gaussians} Gaussians; {len(views.held_out)} held-out views")

    kf_views = [(i, pose) for i, pose, _ in views.keyframes]
    rows = []
    print(f"{'coarse':>6} {'full':>5} {'wall s':>7} {'CPU s':>7} {'PSNR kf':>8} {'held-out':>8}")
    for coarse, full in schedules:
        refined = copy.deepcopy(mapper)
        wall, cpu = time.perf_counter(), time.process_time()
        refine(refined, coarse, full)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        psnr_kf = evaluate(refined, ds, kf_views, list(range(len(kf_views))))[0]
        psnr_ho = evaluate(refined, ds, views.held_out)[0]
        rows.append({"coarse": coarse, "full": full, "wall_s": wall, "cpu_s": cpu, "psnr_kf": psnr_kf,
                     "psnr_heldout": psnr_ho})
        print(f"{coarse:>6} {full:>5} {wall:>7.1f} {cpu:>7.1f} {psnr_kf:>8.2f} {psnr_ho:>8.2f}", flush=True)
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()

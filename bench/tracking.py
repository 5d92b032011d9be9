"""Tracking-only benchmark: run the frontend on a dataset and print ATE (Sim(3)) and frames/s.

    .venv/bin/python -m bench.tracking --data PATH [--flow dis|spynet|raft] [--black N] [--json] [k=v ...]

`--black N` replaces frame N by an all-black image (failure-handling check). Overrides are config
keys as on the CLI (e.g. tracking.window=8 data.size=[320,240]).
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from fgslam.config import load_config
from fgslam.data import dataset_from_config
from fgslam.data.trajectory import write_tum_trajectory
from fgslam.eval.trajectory import ate
from fgslam.session import stream
from fgslam.session.frontend import frontend_only


class _Blacked:
    """`dataset` with frame `black` (if any) blacked out: an untrackable frame in the middle of a run."""

    def __init__(self, dataset, black: int | None):
        self._dataset, self._black = dataset, black

    def __len__(self) -> int:
        return len(self._dataset)

    def __getitem__(self, i: int):
        frame = self._dataset[i]
        return replace(frame, image=np.zeros_like(frame.image)) if i == self._black else frame

    def __getattr__(self, name):
        return getattr(self._dataset, name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--config", default=None)
    parser.add_argument("--flow", default=None, help="tracking.flow override")
    parser.add_argument("--black", type=int, default=None, help="frame index to black out")
    parser.add_argument("--save", default=None, help="write the trajectory (TUM format) here")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    overrides = list(args.overrides) + ([f"tracking.flow={args.flow}"] if args.flow else [])
    cfg = load_config(args.config, overrides)
    cfg["data"]["path"] = args.data
    start = time.perf_counter()     # data.rolling_shutter > 0: the timed part includes the rate pass (flow)
    dataset = dataset_from_config(cfg)
    result = stream(frontend_only(cfg), _Blacked(dataset, args.black)).result
    runtime = time.perf_counter() - start
    if args.save:
        write_tum_trajectory(args.save, result.timestamps, result.poses)
    row = {"data": dataset.name, "flow": cfg["tracking"]["flow"], "frames": len(result.timestamps),
           "keyframes": len(result.keyframe_indices), "rejected": result.rejected,
           "fps": len(result.timestamps) / runtime, "runtime_s": runtime}
    gt = dataset.gt_poses()
    if gt is not None:
        stats = ate((result.timestamps, result.poses), (np.asarray(dataset.timestamps), gt), align="sim3")
        kf = result.keyframe_indices
        stats_kf = ate((result.timestamps[kf], result.keyframe_poses), (np.asarray(dataset.timestamps)[kf], gt[kf]))
        row.update(ate_rmse_m=stats["ate_rmse_m"], ate_rmse_kf_m=stats_kf["ate_rmse_m"],
                   are_rmse_deg=stats["are_rmse_deg"], ate_static_m=stats["ate_static_m"])
    print(" | ".join(f"{k}" for k in row))
    print(" | ".join(f"{v:.4f}" if isinstance(v, float) else str(v) for v in row.values()))
    if args.json:
        print(json.dumps(row))


if __name__ == "__main__":
    main()

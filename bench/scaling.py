"""Does the cost per frame grow with the video? `fgslam run` on prefixes of one sequence, per prefix:
frames, keyframes, Gaussians, wall seconds per stage, frames/s, mean seconds per frame in each quarter
of the prefix, peak RSS.

By default one run of the longest prefix is made and every prefix row is read from its per-frame record
(`run_info.json`: `frame_seconds`, `frame_stage_seconds`, `frame_keyframes`, `frame_gaussians`,
`frame_peak_rss_mb`). A streaming run's first N frames are the same work as a run on frames 0:N, except
what a run does once at the end (final BA, remaining keyframes, refinement, exports): that is the
`finish` column, on the full row only. `--separate` runs every prefix as its own `fgslam run` instead
(each row then includes its own finish).

    .venv/bin/python -m bench.scaling --data DIR [--config configs/synthetic.yaml] [--prefixes 500,1000,2000]
                                      [--tracking-only] [--separate] [--out DIR] [--json] [key=value ...]

Stage columns are the session's timers; `refit` is part of `deformation` (the map re-fits the keyframes
an update bent while it follows the update), so do not add the two.

Flatness figures under the table: the last quarter's mean seconds per frame over the second quarter's,
and the peak-RSS slope (MB per frame) after frame 200.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from fgslam.rundir import RunDir

STAGES = ("loading", "tracking", "backend", "fusion", "mapping", "deformation", "refit")


def run_fgslam(data: str, config: str, out: Path, frames: int | None, tracking_only: bool, overrides) -> dict:
    """One `fgslam run` in its own process (so its peak RSS is its own); returns run_info.json."""
    command = [sys.executable, "-m", "fgslam.cli", "run", "--config", config, "--data", data, "--out", str(out)]
    if frames is not None:
        command += ["--frames", f"0:{frames}"]
    if tracking_only:
        command.append("--tracking-only")
    command += ["viz.rerun=off", *overrides]
    print("+", " ".join(command), file=sys.stderr, flush=True)
    subprocess.run(command, check=True, stdout=sys.stderr)   # keep our stdout for the table or --json
    run = RunDir(out)
    info, metrics = run.read_run_info(), run.read_metrics()
    info["metrics"] = {k: metrics.get(k) for k in ("ate_rmse_m", "are_orient_rmse_deg", "psnr_kf", "psnr_heldout",
                                                   "num_gaussians")}
    return info


def quarter_means(seconds: np.ndarray) -> list[float]:
    return [float(q.mean()) if len(q) else float("nan") for q in np.array_split(seconds, 4)]


def prefix_row(info: dict, frames: int, full: bool) -> dict:
    """The row of the first `frames` frames of a run; `full` adds what the run did after its frame loop."""
    seconds = np.asarray(info["frame_seconds"][:frames])
    stages = {s: float(np.sum(v[:frames])) for s, v in info["frame_stage_seconds"].items()}
    wall = float(seconds.sum())
    row = {"frames": frames, "keyframes": info["frame_keyframes"][frames - 1],
           "gaussians": info["frame_gaussians"][frames - 1],
           "stage_seconds": {s: round(stages.get(s, 0.0), 1) for s in STAGES},
           "loop_seconds": round(wall, 1), "frames_per_s": round(frames / wall, 3) if wall > 0 else None,
           "quarter_s_per_frame": [round(q, 3) for q in quarter_means(seconds)],
           "peak_rss_mb": info["frame_peak_rss_mb"][frames - 1]}
    if full:
        row["finish_seconds"] = round(info["runtime_s"] - wall, 1)
        row["runtime_s"] = round(info["runtime_s"], 1)
        row["peak_rss_mb"] = round(info["peak_rss_mb"], 1)
        row["metrics"] = info["metrics"]
    return row


def flatness(info: dict) -> dict:
    """Last-quarter over second-quarter seconds per frame; peak-RSS growth per frame after frame 200."""
    seconds = np.asarray(info["frame_seconds"])
    quarters = quarter_means(seconds)
    rss = np.asarray(info["frame_peak_rss_mb"])
    start = min(200, len(rss) - 1)
    slope = (rss[-1] - rss[start]) / max(len(rss) - 1 - start, 1)
    return {"last_over_second_quarter": round(quarters[3] / quarters[1], 3),
            "rss_mb_per_frame_after_200": round(float(slope), 4)}


def table(rows: list[dict]) -> str:
    head = ["frames", "kf", "gauss", *STAGES, "loop s", "frames/s", "s/frame by quarter", "finish s", "peak RSS MB"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["frames"], r["keyframes"], r["gaussians"], *(r["stage_seconds"][s] for s in STAGES),
                 r["loop_seconds"], r["frames_per_s"], " / ".join(f"{q:.3f}" for q in r["quarter_s_per_frame"]),
                 r.get("finish_seconds", ""), r["peak_rss_mb"]]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--config", default="configs/synthetic.yaml")
    parser.add_argument("--prefixes", default=None,
                        help="comma-separated frame counts (default: quarters of the sequence)")
    parser.add_argument("--tracking-only", action="store_true")
    parser.add_argument("--separate", action="store_true", help="one run per prefix instead of one run's record")
    parser.add_argument("--out", default=None, help="keep the run directories here")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="scaling-"))
    prefixes = sorted(int(p) for p in args.prefixes.split(",")) if args.prefixes else None
    rows, infos = [], {}
    if args.separate:
        for n in prefixes or []:
            infos[n] = run_fgslam(args.data, args.config, out / f"prefix{n}", n, args.tracking_only, args.overrides)
            rows.append(prefix_row(infos[n], n, full=True))
        full = infos[prefixes[-1]]
    else:
        longest = prefixes[-1] if prefixes else None
        full = run_fgslam(args.data, args.config, out / "run", longest, args.tracking_only, args.overrides)
        total = len(full["frame_seconds"])
        prefixes = prefixes or sorted({max(1, round(total * q / 4)) for q in (1, 2, 3, 4)})
        rows = [prefix_row(full, n, full=n == total) for n in prefixes if n <= total]
    result = {"data": args.data, "config": args.config, "tracking_only": args.tracking_only,
              "overrides": args.overrides, "rows": rows, "flatness": flatness(full), "run_dir": str(out)}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(table(rows))
    f = result["flatness"]
    print(f"\nlongest run: last/second quarter s/frame {f['last_over_second_quarter']}, "
          f"peak RSS +{f['rss_mb_per_frame_after_200']} MB/frame after frame 200; runs in {out}")
    if "metrics" in rows[-1]:
        print("metrics:", json.dumps(rows[-1]["metrics"]))


if __name__ == "__main__":
    main()

"""Rolling-shutter readout of a camera from its video alone: which `data.rolling_shutter` makes consecutive
frames pure rotations (`fgslam.data.rolling_shutter.estimate_readout`; handheld, rotation-heavy video).

    .venv/bin/python -m bench.rolling_shutter --data PATH [--config CFG] [--readouts 0,0.005,...] [--json] [k=v ...]

Prints the mean residual (px) of the pure-rotation fits for every candidate readout (seconds) and the best
one; with `--json` the last line is `{"best_s": .., "residual_px": {"0.0": .., ...}}`. Overrides are config
keys as on the CLI (e.g. data.frames=0:200 data.size=[320,240]).
"""
from __future__ import annotations

import argparse
import json

from fgslam.config import load_config
from fgslam.data import dataset_from_config
from fgslam.data.rolling_shutter import estimate_readout


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--config", default=None)
    parser.add_argument("--readouts", default="0,0.005,0.01,0.015,0.02,0.025,0.03,0.035,0.04,0.05",
                        help="candidate readout times in seconds, comma-separated")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args(argv)
    try:
        candidates = [float(v) for v in args.readouts.split(",")]
    except ValueError:
        parser.error(f"--readouts: expected comma-separated seconds, got {args.readouts!r}")
    cfg = load_config(args.config, args.overrides)
    cfg["data"]["path"] = args.data
    dataset = dataset_from_config(cfg, rectify=False)     # the frames as recorded: the readout is what is sought
    best, table = estimate_readout(dataset, candidates, progress=True)
    print(f"{dataset.name}: {len(dataset)} frames at {dataset.camera.width}x{dataset.camera.height}")
    print("readout (ms) | mean pure-rotation residual (px)")
    for readout, residual in table.items():
        print(f"{readout * 1000:12.1f} | {residual:.4f}{'  <- best' if readout == best else ''}")
    if args.json:
        print(json.dumps({"best_s": best, "residual_px": {str(k): v for k, v in table.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Monocular prior accuracy against GT depth, next to the best constant-depth predictor.

Each frame's prior is aligned to GT by a least-squares scale+shift in the space the prior
declares itself affine in (out.kind: depth -> fit to D, disparity -> fit to 1/D), then
abs-rel and delta<1.25 are measured on depth (clipped to the frame's GT range). The baseline
is, per frame, the constant depth with the lowest possible abs-rel (1/D-weighted median of D),
so a prior "beats constant" only if its structure carries information.

    .venv/bin/python -m bench.mono_prior --data ../shared/data/tum/rgbd_dataset_freiburg1_rpy_frames000-199 \
        --kind pydnet [--frames 0:200:1] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from fgslam.data import open_dataset
from fgslam.priors import KINDS, align_to_depth, best_constant_depth, depth_errors, make_prior


def evaluate(ds, prior) -> list[dict]:
    rows = []
    for i in range(len(ds)):
        frame = ds[i]
        if frame.depth is None or not (frame.depth > 0).any():
            continue
        out = prior(frame.image, frame)
        pred = align_to_depth(out.value, out.kind, frame.depth)
        const = np.full_like(frame.depth, best_constant_depth(frame.depth))
        err, base = depth_errors(pred, frame.depth), depth_errors(const, frame.depth)
        rows.append({"index": frame.index, "space": out.kind, "simulated": out.simulated,
                     "absrel": err["absrel"], "delta1": err["delta1"],
                     "absrel_constant": base["absrel"], "delta1_constant": base["delta1"]})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset folder with GT depth")
    ap.add_argument("--kind", required=True, choices=[k for k in KINDS if k != "none"])
    ap.add_argument("--weights", default=None, help="mono.weights (default per kind)")
    ap.add_argument("--path", default=None, help="mono.path for --kind files")
    ap.add_argument("--frames", default=None, help='"A:B[:S]" frame selection')
    ap.add_argument("--seed", type=int, default=0, help="seed of --kind simulated")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)

    ds = open_dataset(args.data, frames=args.frames)
    options = {"files": {"path": args.path}, "simulated": {"seed": args.seed}}.get(args.kind, {})
    prior = make_prior(args.kind, weights=args.weights, **options)
    t0 = time.perf_counter()
    rows = evaluate(ds, prior)
    seconds = time.perf_counter() - t0
    if not rows:
        print(f"{args.data}: no frame with GT depth", file=sys.stderr)
        return 1
    label = f"{args.kind} (SIMULATED from GT depth)" if prior.simulated else args.kind
    print(f"mono prior {label} on {ds.name}: {len(rows)} frames, aligned in {rows[0]['space']} space")
    print(f"{'frame':>6} {'absrel':>8} {'delta1':>8} {'absrel_c':>9} {'delta1_c':>9}")
    for r in rows:
        print(f"{r['index']:>6} {r['absrel']:8.4f} {r['delta1']:8.4f} {r['absrel_constant']:9.4f} "
              f"{r['delta1_constant']:9.4f}")
    mean = {k: float(np.mean([r[k] for r in rows]))
            for k in ("absrel", "delta1", "absrel_constant", "delta1_constant")}
    wins = sum(r["absrel"] < r["absrel_constant"] for r in rows)
    print(f"{'mean':>6} {mean['absrel']:8.4f} {mean['delta1']:8.4f} {mean['absrel_constant']:9.4f} "
          f"{mean['delta1_constant']:9.4f}   prior beats constant on {wins}/{len(rows)} frames, "
          f"{1e3 * seconds / len(rows):.0f} ms/frame")
    if args.json:
        print(json.dumps({"kind": args.kind, "frames": len(rows), **{k: round(v, 5) for k, v in mean.items()},
                          "space": rows[0]["space"], "simulated": prior.simulated,
                          "wins": wins}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

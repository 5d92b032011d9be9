"""Mapping-only benchmark: the 3DGS mapper on the synthetic scene with GT poses and GT depth.

Every `--kf-every`-th frame is a keyframe (added, then optimised with the default budget); after
the closing colour refinement, PSNR/SSIM are measured on the keyframes (with their exposure, the
Splat-SLAM protocol) and on every 5th non-keyframe (held-out views, no exposure: the MonoGS
protocol). Prints a table; `--json` adds a last JSON line.

    .venv/bin/python -m bench.mapper [--frames 100] [--size 160 120] [--kf-every 4] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fgslam.config import load_config
from fgslam.data import open_dataset
from fgslam.synth import generate
from mapping.losses import psnr, ssim
from mapping.mapper import Mapper


def to_torch(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


def evaluate(mapper: Mapper, ds, indices, camera, kf_of: dict) -> tuple[float, float]:
    psnrs, ssims = [], []
    for i in indices:
        frame = ds[int(i)]
        out = mapper.render(frame.pose, camera.intrinsics, camera.width, camera.height,
                            kf_id=kf_of.get(int(i)))
        target = to_torch(frame.image)
        psnrs.append(psnr(out.color, target))
        ssims.append(float(ssim(out.color, target)))
    return float(np.mean(psnrs)), float(np.mean(ssims))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="synthetic scene folder (default: generate one)")
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--size", type=int, nargs=2, default=[160, 120], metavar=("W", "H"))
    parser.add_argument("--kf-every", type=int, default=4)
    parser.add_argument("--range", default=None, metavar="A:B", help="use only these frames of the scene")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="mapping config overrides, e.g. --set iters_per_keyframe=20")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = generate(Path(tmp) / "synth", frames=args.frames, size=tuple(args.size))
        ds = open_dataset(data, kind="synthetic", frames=args.range)
        camera = ds.camera
        section = load_config(None, [f"mapping.{kv}" for kv in args.set])["mapping"]
        mapper = Mapper(section, seed=0)
        keyframes = list(range(0, len(ds), args.kf_every))
        held_out = [i for i in range(len(ds)) if i % args.kf_every][::5]

        start = time.perf_counter()
        for kf_id, i in enumerate(keyframes):
            frame = ds[i]
            mapper.add_keyframe(kf_id, to_torch(frame.image), torch.from_numpy(frame.depth),
                                frame.pose, camera.intrinsics)
            loss = mapper.optimize()
            print(f"keyframe {kf_id:3d} (frame {i:4d}): loss {loss:.4f}, {mapper.num_gaussians} Gaussians, "
                  f"{time.perf_counter() - start:.1f} s", file=sys.stderr)
        mapping_s = time.perf_counter() - start
        start = time.perf_counter()
        mapper.finalize()
        final_s = time.perf_counter() - start

        kf_of = {i: kf_id for kf_id, i in enumerate(keyframes)}
        psnr_kf, ssim_kf = evaluate(mapper, ds, keyframes, camera, kf_of)
        psnr_ho, ssim_ho = evaluate(mapper, ds, held_out, camera, {})

    result = {"frames": len(ds), "width": camera.width, "height": camera.height,
              "keyframes": len(keyframes), "held_out": len(held_out),
              "backend": mapper.config.backend, "gaussians": mapper.num_gaussians,
              "psnr_kf": psnr_kf, "ssim_kf": ssim_kf, "psnr_heldout": psnr_ho, "ssim_heldout": ssim_ho,
              "s_per_keyframe": mapping_s / len(keyframes), "finalize_s": final_s,
              "total_s": mapping_s + final_s}
    print(f"mapping-only, synthetic scene {camera.width}x{camera.height}, {len(ds)} frames, "
          f"backend {result['backend']}, GT poses + GT depth")
    print(f"{'views':<10} {'count':>6} {'PSNR dB':>8} {'SSIM':>6}")
    print(f"{'keyframes':<10} {len(keyframes):>6} {psnr_kf:>8.2f} {ssim_kf:>6.3f}")
    print(f"{'held-out':<10} {len(held_out):>6} {psnr_ho:>8.2f} {ssim_ho:>6.3f}")
    print(f"gaussians {mapper.num_gaussians}, {result['s_per_keyframe']:.2f} s per keyframe, "
          f"final refinement {final_s:.1f} s, total {result['total_s']:.1f} s")
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
